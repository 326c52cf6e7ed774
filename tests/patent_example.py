"""The printed example of CN102323758A, shared by the geometry and decoupler tests."""

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
PATENT_HEX = ROOT / "config" / "patent-hex.toml"
TILTED_HEX = ROOT / "config" / "tilted-hex.toml"

#: The printed M_rel of CN102323758A (rows x, y, z, θ, φ, ψ; patent's own y/z directions).
PRINTED_M_REL = np.array(
    [
        [-0.5, -0.5, 1, -0.5, -0.5, 1],
        [-1, 1, 0, -1, 1, 0],
        [1, 1, 1, 1, 1, 1],
        [0.5, -0.5, -1, -0.5, 0.5, 1],
        [1, 1, 0, -1, -1, 0],
        [1, -1, 1, -1, 1, -1],
    ],
    dtype=float,
)
