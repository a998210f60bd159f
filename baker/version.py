"""The package version (a leaf: the pipeline writes it into every manifest)."""

__version__ = "0.1.0"
