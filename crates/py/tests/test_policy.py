"""Checkpoints as PyTorch modules: outputs equal `pedigree act`'s (the Rust
policy, as `pedigree eval` runs it) on real observations of a tiny trained
checkpoint, and manifests the reader does not understand are refused."""

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

import pedigree

torch = pytest.importorskip("torch")

ROOT = Path(__file__).resolve().parents[3]
BIN = os.environ.get("PEDIGREE_BIN", str(ROOT / "target/release/pedigree"))

TINY = """
name = "tiny"
threads = 1
checkpoint_every = 2
[budget]
iterations = 3
[env]
num_envs = 2
[[env.terrains]]
kind = "flat"
difficulty = 0.0
[[env.terrains]]
kind = "rough"
difficulty = 0.5
[policy]
actor_hidden = [16, 8]
critic_hidden = [16]
{policy}
[ppo]
steps_per_env = 4
epochs = 1
minibatches = 2
"""


def train_tiny(tmp_path: Path, policy: str) -> Path:
    job = tmp_path / "tiny.toml"
    job.write_text(TINY.format(policy=policy))
    subprocess.run(
        [BIN, "train", str(job), "--out", str(tmp_path / "runs")],
        check=True,
        capture_output=True,
    )
    return tmp_path / "runs/tiny/checkpoints/latest.json"


def real_observations(job: Path, n: int = 24) -> np.ndarray:
    env = pedigree.make_vec_env(job, num_envs=4, seed=2)
    env.action_space.seed(2)
    obs, _ = env.reset(seed=2)
    rows = [obs]
    while sum(len(r) for r in rows) < n:
        obs, *_ = env.step(env.action_space.sample() * 0.3)
        rows.append(obs)
    return np.concatenate(rows)[:n]


@pytest.mark.parametrize(
    "policy",
    [
        "",  # ELU, scalar σ, normalised observations
        'activation = "tanh"\nstate_dependent_std = true\n',
        'std_param = "log"\nnormalize_obs = false\nactivation = "relu"\n',
    ],
)
def test_the_module_gives_what_pedigree_act_gives(tmp_path, policy):
    manifest = train_tiny(tmp_path, policy)
    obs = real_observations(tmp_path / "tiny.toml")
    obs_file = tmp_path / "obs.json"
    obs_file.write_text(json.dumps(obs.tolist()))
    out = subprocess.run(
        [BIN, "act", str(manifest), "--obs", str(obs_file)],
        check=True,
        capture_output=True,
        text=True,
    )
    rust = json.loads(out.stdout)
    net = pedigree.load_policy(manifest)
    assert isinstance(net, torch.nn.Module)
    env = pedigree.make_vec_env(tmp_path / "tiny.toml", num_envs=1)
    assert net.layout_hash == env.layout_hash
    with torch.no_grad():
        mean, std, value = net(torch.from_numpy(obs))
    for name, ours, theirs in [("mean", mean, rust["mean"]), ("std", std, rust["std"]), ("value", value, rust["value"])]:
        np.testing.assert_allclose(ours.numpy(), np.asarray(theirs, dtype=np.float32), rtol=1e-5, atol=1e-6, err_msg=name)
    # A trained checkpoint's normaliser has seen observations.
    if "normalize_obs = false" not in policy:
        assert net.normalizer.count.item() > 0
    assert net.act(obs).shape == (len(obs), 12)
    # Exported (torch.export), saved and loaded back, it gives the same outputs.
    path = tmp_path / "policy.pt2"
    torch.export.save(net.export(), str(path))
    exported = torch.export.load(str(path)).module()
    with torch.no_grad():
        for ours, again in zip((mean, std, value), exported(torch.from_numpy(obs))):
            torch.testing.assert_close(again, ours)


def test_a_manifest_it_does_not_understand_is_refused_with_the_reason(tmp_path):
    manifest = train_tiny(tmp_path, "")
    good = json.loads(manifest.read_text())

    def refused(change, match):
        m = json.loads(json.dumps(good))
        change(m)
        path = manifest.with_name("edited.json")
        path.write_text(json.dumps(m))
        with pytest.raises(pedigree.CheckpointError, match=match):
            pedigree.load_policy(path)

    refused(lambda m: m.update(format_version=9), "format_version` is 9")
    refused(lambda m: m.update(kind="something-else"), "not a pedigree policy")
    refused(lambda m: m["policy"].update(activation="swish"), "activation` 'swish'")
    refused(lambda m: m["policy"].update(dropout=0.1), "does not know: \\['dropout'\\]")
    refused(lambda m: m["weights"].update(sha256="0" * 64), "sha256 is")
    refused(lambda m: m["policy"].update(actor_hidden=[32, 8]), "tensor `actor.0.bias` has shape \\[16\\], the architecture needs \\[32\\]")
    refused(lambda m: m["weights"].update(file="../x.safetensors"), "plain file name")
    with pytest.raises(pedigree.CheckpointError, match="not a safetensors file"):
        pedigree.read_safetensors(b"abc", "x")
