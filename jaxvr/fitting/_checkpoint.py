"""Fit checkpoints: the parameters and solver state of a fit, written atomically to one .npz and
read back to resume with the steps of an uninterrupted run."""

import json
import os
import zipfile

import jax
import jax.numpy as jnp
import numpy as np

from .._files import atomic_write

CHECKPOINT_FORMAT = "jaxvr.fit/1"


def _leaves(tree) -> list[np.ndarray]:
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def save_checkpoint(path, *, y, state, step: int, history: dict, best_y, best_loss: float,
                    best_step: int, meta: dict) -> str:
    """Write a fit checkpoint atomically (`np.savez` to a temporary file, then `os.replace`):
    raw parameter leaves, solver-state leaves, best iterate, step and history `(steps,)`."""
    path = os.fspath(path)
    arrays = {"format": np.asarray(CHECKPOINT_FORMAT), "meta": np.asarray(json.dumps(meta)),
              "step": np.asarray(step), "best_loss": np.asarray(best_loss),
              "best_step": np.asarray(best_step)}
    for i, x in enumerate(_leaves(y)):
        arrays[f"param_{i}"] = x
    for i, x in enumerate(_leaves(best_y)):
        arrays[f"best_param_{i}"] = x
    for i, x in enumerate(_leaves(state)):
        arrays[f"state_{i}"] = x
    for k, v in history.items():
        arrays[f"history_{k}"] = np.asarray(v, np.float64)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)

    def write(tmp):
        with open(tmp, "wb") as f:  # a file object: np.savez appends no ".npz" to the name
            np.savez(f, **arrays)

    atomic_write(path, write)
    return path


def load_checkpoint(path) -> dict:
    """Read a checkpoint written by `fit`: `{"meta", "step", "params", "state", "best_params",
    "best_loss", "best_step", "history"}` (leaves as NumPy lists, history `(steps,)` arrays)."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"resume: checkpoint {path} does not exist")
    if not zipfile.is_zipfile(path):  # np.load would leave the file open on a bad zip
        raise ValueError(f"resume: {path} is not a jaxvr fit checkpoint (not a .npz file)")
    try:
        z = np.load(path, allow_pickle=False)
    except (ValueError, OSError, zipfile.BadZipFile) as err:
        raise ValueError(f"resume: {path} is not a jaxvr fit checkpoint (not a readable .npz: "
                         f"{err})") from None
    with z:
        if "format" not in z or str(z["format"]) != CHECKPOINT_FORMAT:
            raise ValueError(f"resume: {path} is not a jaxvr fit checkpoint")
        keys = list(z.keys())

        def group(prefix):
            idx = sorted(int(k[len(prefix):]) for k in keys if k.startswith(prefix)
                         and k[len(prefix):].isdigit())
            return [z[f"{prefix}{i}"] for i in idx]

        return {
            "meta": json.loads(str(z["meta"])), "step": int(z["step"]),
            "params": group("param_"), "state": group("state_"),
            "best_params": group("best_param_"), "best_loss": float(z["best_loss"]),
            "best_step": int(z["best_step"]),
            "history": {k[len("history_"):]: z[k] for k in keys if k.startswith("history_")},
        }


def restore(template, leaves, what: str):
    t_leaves, treedef = jax.tree_util.tree_flatten(template)
    if len(t_leaves) != len(leaves):
        raise ValueError(f"resume: checkpoint has {len(leaves)} {what} arrays, this fit has "
                         f"{len(t_leaves)}")
    out = []
    for t, x in zip(t_leaves, leaves, strict=True):
        if tuple(t.shape) != tuple(x.shape):
            raise ValueError(f"resume: {what} array of shape {x.shape} in the checkpoint, "
                             f"{tuple(t.shape)} in this fit")
        out.append(jnp.asarray(x, dtype=t.dtype))
    return jax.tree_util.tree_unflatten(treedef, out)


__all__ = ["CHECKPOINT_FORMAT", "load_checkpoint", "restore", "save_checkpoint"]
