"""A synthetic SMPL-layout model file for tests (no SMPL data exists here and none may be committed).

Its rest joints are given by the caller; each joint owns a few vertices (a small tetrahedron
around the joint, skinned rigidly to it), and ``J_regressor`` picks each joint's first vertex.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import scipy.sparse

from scale_render.motion.skeleton import NUM_JOINTS, SMPL_PARENTS


def synthetic_smpl_arrays(rest_joints: np.ndarray, num_betas: int = 10, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    offsets = np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0], [0, 0, 0.02]], dtype=np.float64)
    vertices = (rest_joints[:, None, :] + offsets[None]).reshape(-1, 3)
    num_vertices = vertices.shape[0]
    faces = np.array(
        [
            [4 * j + a, 4 * j + b, 4 * j + c]
            for j in range(NUM_JOINTS)
            for a, b, c in ((1, 2, 3), (0, 2, 1), (0, 1, 3), (0, 3, 2))
        ],
        dtype=np.int64,
    )
    weights = np.zeros((num_vertices, NUM_JOINTS))
    weights[np.arange(num_vertices), np.arange(num_vertices) // 4] = 1.0
    regressor = np.zeros((NUM_JOINTS, num_vertices))
    regressor[np.arange(NUM_JOINTS), 4 * np.arange(NUM_JOINTS)] = 1.0
    kintree = np.stack([np.array(SMPL_PARENTS) % (2**32), np.arange(NUM_JOINTS)]).astype(np.int64)
    uvs = rng.random((num_vertices, 2))
    return {
        "v_template": vertices,
        "f": faces,
        "weights": weights,
        "J_regressor": regressor,
        "kintree_table": kintree,
        "shapedirs": np.zeros((num_vertices, 3, num_betas)),
        "posedirs": np.zeros((num_vertices, 3, 207)),
        "vt": uvs,
        "ft": faces.copy(),
    }


def write_smpl_npz(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    np.savez(path, **arrays)
    return path


def write_smpl_pkl(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    """Like the official files: a latin-1 protocol-2 pickle with a sparse J_regressor."""
    data = dict(arrays)
    data["J_regressor"] = scipy.sparse.csc_matrix(arrays["J_regressor"])
    with open(path, "wb") as f:
        pickle.dump(data, f, protocol=2)
    return path
