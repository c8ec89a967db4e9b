"""crawlies.optim."""
