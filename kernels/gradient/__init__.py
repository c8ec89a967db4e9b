"""The differentiable rollout: fitness gradients through the simulation, with checkpointing.

- :mod:`~crawlies.kernels.gradient.simulator`: :class:`DiffSimulator`, the entry point (segments,
  checkpoints, the chain rule to each program's parameters through its ``parameter_gradient``);
- :mod:`~crawlies.kernels.gradient.engines`: the engines that run a segment forward and back —
  ``"replay"`` (recorded launches, hand-written adjoints where there are some, optionally captured as
  graphs) and ``"tape"`` (Warp's tape and its generated adjoints), which check each other;
- :mod:`~crawlies.kernels.gradient.step_kernels`: the per-step kernels, one launch per element family, each
  step's state in its own history row so nothing the reverse pass needs is overwritten;
- :mod:`~crawlies.kernels.gradient.adjoints`: the hand-written adjoints, the one deliberate mirror of the
  forward physics, each tested against Warp's generated adjoint.

The kernels call the same force laws (:mod:`crawlies.kernels.physics`) and step pieces
(:mod:`crawlies.kernels.step`) as the forward backends.
"""
