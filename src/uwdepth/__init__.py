"""uwdepth: self-supervised monocular depth estimation underwater."""

__version__ = "0.1.0"
