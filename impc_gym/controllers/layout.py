"""Named slices of a packed input vector: every compiled control step takes one flat vector, which
the controller writes in place from NumPy and the symbolic side unpacks by name."""

from __future__ import annotations


class Layout:
    """Named slices of a packed input vector, in the order of the keyword arguments.

    Args:
        sizes: each field's name and length.
    """

    def __init__(self, **sizes: int):
        self.slices: dict[str, slice] = {}
        offset = 0
        for name, size in sizes.items():
            self.slices[name] = slice(offset, offset + size)
            offset += size
        self.size = offset

    def unpack(self, z) -> dict:
        """``{name: z[slice]}`` of a packed vector ``z`` (NumPy or CasADi)."""
        return {name: z[sl] for name, sl in self.slices.items()}
