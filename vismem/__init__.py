"""vismem: robot motion control from a visual memory (Remazeilles, Chaumette, Gros, ICRA 2004)."""

__version__ = "0.1.0"
