"""Working with recordings after the run: plots, GIF, republishing, inspection (docs/architecture.md §6)."""
