"""Shape checks shared by the ops: one clear ValueError that names the argument and the shapes seen."""

from __future__ import annotations

from torch import Tensor


def check_shape(name: str, x: Tensor, dims: tuple, sizes: dict, *, floating: bool = False) -> None:
    """Check ``x`` against ``dims``: ints are fixed sizes, strings are named sizes (``"B"``, ``"N"``) that must agree
    across every argument checked with the same ``sizes`` dict (filled in as names are first seen)."""
    want = "(" + ", ".join(str(d) for d in dims) + ")"
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor of shape {want}, got {type(x).__name__}")
    if x.ndim != len(dims):
        raise ValueError(f"{name} must have shape {want}, got {tuple(x.shape)}")
    for d, s in zip(dims, x.shape):
        if isinstance(d, int):
            if d != s:
                raise ValueError(f"{name} must have shape {want}, got {tuple(x.shape)}")
        elif d in sizes and sizes[d][0] != s:
            seen, other = sizes[d]
            raise ValueError(f"{name} has {d}={s} (shape {tuple(x.shape)}) but {other} has {d}={seen}")
        else:
            sizes.setdefault(d, (s, name))
    if floating and not x.is_floating_point():
        raise ValueError(f"{name} must be floating point, got {x.dtype}")
