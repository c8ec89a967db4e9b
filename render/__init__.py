"""crawlies.render."""
