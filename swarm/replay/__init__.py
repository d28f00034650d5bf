"""Working with recordings after the run: plots, GIF, republishing, inspection (DESIGN §6)."""
