"""On PYTHONPATH in a test, this stands in for a missing wandb package: importing it fails as a missing one does."""

raise ImportError("No module named 'wandb'")
