"""pcframework subpackage."""
