"""The scene's volume: the grid and its placement, its lookup, classification, pre-integration."""
