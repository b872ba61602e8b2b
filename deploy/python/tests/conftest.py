"""What the tests share: the repository root (the shipped sources), a numpy φ read straight from
a safetensors file (an evaluation independent of the package's), and the `arcrl` executable."""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[3]
PRETRAINED = ROOT / "deploy" / "pretrained"


def numpy_mlp(path: Path):
    """The MLP in an arcrl safetensors file as a numpy function: layer l is x·W + b with W
    (in × out) row-major, ReLU between layers, a linear output."""
    with open(path, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        header = json.loads(f.read(n))
        data = f.read()
    meta = header["__metadata__"]
    sizes = [int(s) for s in meta["sizes"].split(",")]
    lo, hi = header["params"]["data_offsets"]
    params = np.frombuffer(data[lo:hi], np.float32)

    def forward(x):
        a, off = np.asarray(x, np.float64), 0
        for layer, (i, o) in enumerate(zip(sizes, sizes[1:])):
            w = params[off : off + i * o].reshape(i, o)
            b = params[off + i * o : off + (i + 1) * o]
            off += (i + 1) * o
            a = a @ w + b
            if layer + 2 < len(sizes):
                a = np.maximum(a, 0)
        return a

    return forward, int(meta["version"]), sizes


def arcrl_executable() -> Path | None:
    """The `arcrl` command: $ARCRL_BIN, else what cargo built in the workspace's target/."""
    if os.environ.get("ARCRL_BIN"):
        return Path(os.environ["ARCRL_BIN"])
    for p in ["target/debug/arcrl-under-test", "target/debug/arcrl", "target/release/arcrl"]:
        if (ROOT / p).is_file():
            return ROOT / p
    return None


@pytest.fixture
def rng():
    return np.random.default_rng(0)
