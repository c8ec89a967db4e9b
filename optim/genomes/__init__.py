"""Controller genomes ("brains"): op-code sequences, expression trees, periodic (CPG) controllers and the
gait-structured genome that decodes to a CPG.

Plain NumPy data with a JSON form and a plain-Python evaluation (the reference the device programs of
:mod:`crawlies.kernels.control` are tested against). Every controller writes one command per *channel* of
its creature: muscles, then actuated angular springs (commands in [-1, 1]), then claws (closed when the
command is > 0); see :mod:`crawlies.creatures.spec`. The device side reads them through the protocols of
:mod:`crawlies.kernels.programs` (dispatching on a program's ``kind``) and never imports this package.

One module per family (:mod:`.opcodes`, :mod:`.trees`, :mod:`.cpg`, :mod:`.gait`); :mod:`.programs` holds
what applies to any program (the union :data:`Program`, the file form, the robustness nudges) and
:mod:`.common` what the families share. Everything is re-exported here.
"""

from crawlies.kernels.programs import (
    ACTUATOR_KINDS,
    OP_CLOSE,
    OP_CONTRACT,
    OP_EXTEND,
    OP_KIND_COUNT,
    OP_NAMES,
    OP_NOTHING,
    OP_OPEN,
    OP_WAVE_CONTRACT,
    OP_WAVE_EXTEND,
    WAVE_KINDS,
)
from crawlies.optim.genomes.common import (
    CONTROLLER_FORMAT_VERSION,
    PERTURB_SEED,
    READABLE_CONTROLLER_FORMAT_VERSIONS,
    check_sigma,
    weighted_index,
)
from crawlies.optim.genomes.cpg import CPG_FIELDS, CpgConfig, CpgProgram, cpg_vector_gradient
from crawlies.optim.genomes.gait import GaitConfig, GaitLayout, gait_layout
from crawlies.optim.genomes.opcodes import (
    Op,
    OpcodeConfig,
    OpcodeProgram,
    opcode_parameter_gradient,
    opcode_table_sources,
    random_group,
    random_op,
    wave_strides,
)
from crawlies.optim.genomes.programs import (
    CONTROLLER_KINDS,
    Program,
    perturb_program,
    perturbed_copies,
    program_from_dict,
    program_to_dict,
)
from crawlies.optim.genomes.trees import (
    OPERATORS,
    PROTECTED_DIV_EPS,
    TERMINALS,
    TreeConfig,
    TreeNode,
    TreeProgram,
    random_terminal,
    random_tree,
)

__all__ = [
    "ACTUATOR_KINDS",
    "CONTROLLER_FORMAT_VERSION",
    "CONTROLLER_KINDS",
    "CPG_FIELDS",
    "OPERATORS",
    "OP_CLOSE",
    "OP_CONTRACT",
    "OP_EXTEND",
    "OP_KIND_COUNT",
    "OP_NAMES",
    "OP_NOTHING",
    "OP_OPEN",
    "OP_WAVE_CONTRACT",
    "OP_WAVE_EXTEND",
    "PERTURB_SEED",
    "PROTECTED_DIV_EPS",
    "READABLE_CONTROLLER_FORMAT_VERSIONS",
    "TERMINALS",
    "WAVE_KINDS",
    "CpgConfig",
    "CpgProgram",
    "GaitConfig",
    "GaitLayout",
    "Op",
    "OpcodeConfig",
    "OpcodeProgram",
    "Program",
    "TreeConfig",
    "TreeNode",
    "TreeProgram",
    "check_sigma",
    "cpg_vector_gradient",
    "gait_layout",
    "opcode_parameter_gradient",
    "opcode_table_sources",
    "perturb_program",
    "perturbed_copies",
    "program_from_dict",
    "program_to_dict",
    "random_group",
    "random_op",
    "random_terminal",
    "random_tree",
    "wave_strides",
    "weighted_index",
]
