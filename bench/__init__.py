"""btbench: compare ways of composing sub-controllers inside behavior trees."""

__version__ = "0.1.0"
