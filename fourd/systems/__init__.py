"""LightningModules ("systems"): they only wire networks, losses, logging and optimisers."""
