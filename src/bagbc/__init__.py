"""bagbc: bagged behaviour cloning for generalisable manipulation."""
__version__ = "0.1.0"
