"""crawlies.kernels."""
