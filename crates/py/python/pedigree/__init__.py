"""pedigree from Python.

* :func:`make_vec_env` gives the pup and its terrains as a Gymnasium vector
  env (:class:`PupVectorEnv`), stepped in Rust without the GIL;
  :func:`make_env` gives one pup as a plain ``gymnasium.Env``.
* :func:`load_policy` gives a checkpoint as a ``torch.nn.Module``
  (:class:`PedigreePolicy`; needs torch, imported on first use).
* Errors pedigree reports (a bad config field, a bad URDF) are raised as
  :class:`PedigreeError`, a ``ValueError``, with pedigree's own message.

See docs/python.md in the repository.
"""

from ._pedigree import PedigreeError, Sim, rust_rollout, rust_steps_per_second
from ._vector import PupEnv, PupVectorEnv, make_env, make_vec_env

__all__ = [
    "CheckpointError",
    "PedigreeError",
    "PedigreePolicy",
    "load_policy",
    "PupEnv",
    "PupVectorEnv",
    "Sim",
    "make_env",
    "make_vec_env",
    "rust_rollout",
    "rust_steps_per_second",
]


def __getattr__(name):
    # torch is needed for checkpoints only: the env works without it.
    if name in ("load_policy", "PedigreePolicy", "CheckpointError", "read_safetensors"):
        from . import _policy

        return getattr(_policy, name)
    raise AttributeError(f"module 'pedigree' has no attribute {name!r}")
