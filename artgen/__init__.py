"""artgen: articulated objects -> multi-view training data for LARM, and the model."""
__version__ = "0.1.0"
