"""animgan: one clean, validated training set of human motion, and a generator trained on it."""

__version__ = "0.1.0"
