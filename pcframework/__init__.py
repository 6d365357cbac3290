"""pcframework: automated rewards from LLM-generated progress functions."""

__version__ = "0.1.0"
