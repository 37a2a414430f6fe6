"""pedigree checkpoints as PyTorch modules.

A checkpoint is a JSON manifest (architecture, spec, provenance, the
weights file's size and sha256) beside a safetensors file of every variable
of the Rust actor-critic (``crates/learn/src/policy.rs``). This module
rebuilds that network in PyTorch and loads the weights into it; its forward
pass is the Rust policy's, which ``crates/py/tests/test_policy.py`` checks
against ``pedigree act`` on real observations.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
from pathlib import Path
from typing import Union

import torch

# The manifests this reader understands (crates/learn/src/checkpoint.rs).
KIND = "pedigree-policy"
FORMAT_VERSION = 1

# The Rust policy's constants (crates/learn/src/policy.rs); the test against
# `pedigree act` fails if they drift apart.
NORM_EPS = 1e-2
NORM_CLIP = 5.0
MIN_STD = 1e-3
LOG_STD_RANGE = (-7.0, 2.0)

ACTIVATIONS = {"elu": torch.nn.functional.elu, "relu": torch.relu, "tanh": torch.tanh}
STD_PARAMS = ("scalar", "log")
POLICY_FIELDS = {
    "actor_hidden",
    "critic_hidden",
    "activation",
    "init_std",
    "std_param",
    "state_dependent_std",
    "normalize_obs",
}

_DTYPES = {
    "F64": torch.float64,
    "F32": torch.float32,
    "F16": torch.float16,
    "BF16": torch.bfloat16,
    "I64": torch.int64,
    "I32": torch.int32,
    "I16": torch.int16,
    "I8": torch.int8,
    "U8": torch.uint8,
    "BOOL": torch.bool,
}


class CheckpointError(ValueError):
    """A checkpoint this reader refuses; the message names the file and why."""


def read_safetensors(data: bytes, name: str = "<bytes>") -> dict[str, torch.Tensor]:
    """The tensors of a safetensors file's bytes (the format: an 8-byte
    little-endian header length, a JSON header, then the raw data)."""
    if len(data) < 8:
        raise CheckpointError(f"{name}: not a safetensors file (under 8 bytes)")
    (n,) = struct.unpack("<Q", data[:8])
    if 8 + n > len(data):
        raise CheckpointError(f"{name}: its header claims {n} bytes, the file has {len(data) - 8}")
    try:
        header = json.loads(data[8 : 8 + n])
    except ValueError as e:
        raise CheckpointError(f"{name}: its header is not JSON: {e}") from None
    body = memoryview(data)[8 + n :]
    tensors = {}
    for key, info in header.items():
        if key == "__metadata__":
            continue
        dtype = _DTYPES.get(info.get("dtype"))
        if dtype is None:
            raise CheckpointError(f"{name}: tensor `{key}` has dtype {info.get('dtype')!r}")
        start, end = info["data_offsets"]
        shape = info["shape"]
        if not 0 <= start <= end <= len(body):
            raise CheckpointError(f"{name}: tensor `{key}` lies outside the file")
        t = torch.frombuffer(bytearray(body[start:end]), dtype=dtype) if end > start else torch.empty(0, dtype=dtype)
        count = 1
        for s in shape:
            count *= s
        if t.numel() != count:
            raise CheckpointError(f"{name}: tensor `{key}` has {t.numel()} values for shape {shape}")
        tensors[key] = t.reshape(shape)
    return tensors


class _Normalizer(torch.nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.zeros(1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean) / (self.var.sqrt() + NORM_EPS)).clamp(-NORM_CLIP, NORM_CLIP)


def _mlp(inputs: int, hidden: list[int], outputs: int) -> torch.nn.ModuleList:
    widths = [inputs, *hidden, outputs]
    return torch.nn.ModuleList(torch.nn.Linear(a, b) for a, b in zip(widths, widths[1:]))


class PedigreePolicy(torch.nn.Module):
    """A pedigree actor-critic: ``forward(raw_obs)`` gives ``(mean, std,
    value)``, the action mean μ and std σ (``[B, A]``) and the critic's value
    (``[B]``), on raw observations, as ``pedigree eval`` and a parent
    relabelling a child's states compute them. ``manifest`` is the parsed
    JSON it was loaded from."""

    def __init__(self, manifest: dict):
        super().__init__()
        policy, spec = manifest["policy"], manifest["spec"]
        self.manifest = manifest
        self.obs_dim, self.action_dim = spec["obs_dim"], spec["action_dim"]
        self.layout_hash = int(spec["layout_hash"], 16)
        self._activation = ACTIVATIONS[policy["activation"]]
        self._std_param = policy["std_param"]
        self._normalize = policy["normalize_obs"]
        self.actor = _mlp(self.obs_dim, policy["actor_hidden"], self.action_dim)
        self.critic = _mlp(self.obs_dim, policy["critic_hidden"], 1)
        if policy["state_dependent_std"]:
            self.std_head = torch.nn.Linear(policy["actor_hidden"][-1], self.action_dim)
            self.std = None
        else:
            self.std_head = None
            self.std = torch.nn.Parameter(torch.ones(self.action_dim))
        self.normalizer = _Normalizer(self.obs_dim)

    def _hidden(self, layers: torch.nn.ModuleList, x: torch.Tensor) -> torch.Tensor:
        for layer in layers[:-1]:
            x = self._activation(layer(x))
        return x

    def normalize(self, raw_obs: torch.Tensor) -> torch.Tensor:
        """Raw observations as the networks see them."""
        return self.normalizer(raw_obs) if self._normalize else raw_obs

    def forward(self, raw_obs: torch.Tensor):
        x = self.normalize(raw_obs)
        h = self._hidden(self.actor, x)
        mean = self.actor[-1](h)
        if self.std_head is not None:
            std = self.std_head(h).clamp(*LOG_STD_RANGE).exp()
        elif self._std_param == "scalar":
            std = self.std.clamp_min(MIN_STD).expand_as(mean)
        else:
            std = self.std.exp().clamp_min(MIN_STD).expand_as(mean)
        value = self.critic[-1](self._hidden(self.critic, x)).squeeze(-1)
        return mean, std, value

    def export(self) -> "torch.export.ExportedProgram":
        """The module as a ``torch.export`` program, any batch size
        (``torch.export.save`` it; ``torch.export.load(f).module()`` runs it,
        and AOTInductor compiles it for C++): same ``(mean, std, value)``."""
        example = torch.zeros(2, self.obs_dim, device=self.normalizer.mean.device)
        batch = torch.export.Dim("batch")
        with torch.no_grad():
            return torch.export.export(
                self.eval(), (example,), dynamic_shapes={"raw_obs": {0: batch}}
            )

    @torch.no_grad()
    def act(self, raw_obs, deterministic: bool = True) -> torch.Tensor:
        """Actions for raw observations: the mean, or a sample of N(μ, σ)."""
        mean, std, _ = self(torch.as_tensor(raw_obs, dtype=torch.float32))
        return mean if deterministic else torch.normal(mean, std)


def _check_manifest(m: dict, path: Path) -> None:
    def refuse(why: str):
        raise CheckpointError(f"{path}: {why}")

    if not isinstance(m, dict):
        refuse("not a JSON object")
    if m.get("kind") != KIND:
        refuse(f"`kind` is {m.get('kind')!r}, not {KIND!r}: not a pedigree policy")
    if m.get("format_version") != FORMAT_VERSION:
        refuse(
            f"`format_version` is {m.get('format_version')!r}; this reader knows {FORMAT_VERSION} "
            "(a newer pedigree wrote it: update the Python package)"
        )
    for field in ("spec", "policy", "weights"):
        if not isinstance(m.get(field), dict):
            refuse(f"`{field}` is missing")
    p = m["policy"]
    unknown = set(p) - POLICY_FIELDS
    if unknown:
        refuse(f"`policy` has fields this reader does not know: {sorted(unknown)}")
    missing = POLICY_FIELDS - set(p)
    if missing:
        refuse(f"`policy` lacks {sorted(missing)}")
    if p["activation"] not in ACTIVATIONS:
        refuse(f"`policy.activation` {p['activation']!r} is not one of {sorted(ACTIVATIONS)}")
    if p["std_param"] not in STD_PARAMS:
        refuse(f"`policy.std_param` {p['std_param']!r} is not one of {list(STD_PARAMS)}")
    if p["state_dependent_std"] and not p["actor_hidden"]:
        refuse("`policy.state_dependent_std` needs a hidden layer in `actor_hidden`")


def load_policy(manifest: Union[str, os.PathLike], device: Union[str, torch.device] = "cpu") -> PedigreePolicy:
    """Loads a pedigree checkpoint as a :class:`PedigreePolicy`.

    ``manifest`` is a checkpoint's ``*.json`` or a folder holding
    ``latest.json``. The weights file must have the size and sha256 the
    manifest records, and hold exactly the network's tensors; anything else
    raises :class:`CheckpointError` naming the file and the reason."""
    path = Path(manifest)
    if path.is_dir():
        path = path / "latest.json"
    try:
        m = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise CheckpointError(f"{path}: {e}") from None
    _check_manifest(m, path)
    w = m["weights"]
    file = str(w.get("file", ""))
    if not file or "/" in file or "\\" in file or file.startswith("."):
        raise CheckpointError(f"{path}: weights file name {file!r} must be a plain file name")
    weights = path.parent / file
    try:
        data = weights.read_bytes()
    except OSError as e:
        raise CheckpointError(f"{weights}: {e}") from None
    if len(data) != w.get("bytes"):
        raise CheckpointError(f"{weights}: {len(data)} bytes, the manifest says {w.get('bytes')}")
    digest = hashlib.sha256(data).hexdigest()
    if digest != w.get("sha256"):
        raise CheckpointError(f"{weights}: sha256 is {digest}, the manifest says {w.get('sha256')}")
    tensors = read_safetensors(data, str(weights))
    net = PedigreePolicy(m)
    expected = net.state_dict()
    extra = sorted(set(tensors) - set(expected))
    lacking = sorted(set(expected) - set(tensors))
    if extra or lacking:
        raise CheckpointError(
            f"{weights}: does not fit the architecture in {path.name} "
            f"(not part of it: {extra}; missing: {lacking})"
        )
    for key, t in tensors.items():
        if tuple(t.shape) != tuple(expected[key].shape):
            raise CheckpointError(
                f"{weights}: tensor `{key}` has shape {list(t.shape)}, the architecture needs {list(expected[key].shape)}"
            )
    net.load_state_dict({k: t.to(torch.float32) for k, t in tensors.items()}, strict=True)
    return net.to(device).eval()
