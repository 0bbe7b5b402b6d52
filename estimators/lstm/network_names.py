"""Canonical weight names shared by the PyTorch network and the NumPy inference (no torch)."""

WEIGHT_NAMES: tuple[str, ...] = ("lstm.weight_ih", "lstm.weight_hh", "lstm.bias",
                                 "dense.weight", "dense.bias", "out.weight", "out.bias")


def weight_shapes(n_inputs: int, hidden_size: int, dense_size: int) -> dict[str, tuple[int, ...]]:
    """Expected shape of each canonical weight for the given sizes."""
    h4 = 4 * hidden_size
    return {"lstm.weight_ih": (h4, n_inputs), "lstm.weight_hh": (h4, hidden_size),
            "lstm.bias": (h4,), "dense.weight": (dense_size, hidden_size),
            "dense.bias": (dense_size,), "out.weight": (1, dense_size), "out.bias": (1,)}


def count(shapes: dict[str, tuple[int, ...]]) -> int:
    """Number of parameters in weights of these shapes."""
    total = 0
    for shape in shapes.values():
        n = 1
        for d in shape:
            n *= d
        total += n
    return total
