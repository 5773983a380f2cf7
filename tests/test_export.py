"""ONNX policy export and the host-side loader: parity with torch, metadata, refusals, no torch."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")

from codesign.env import EnvConfig, TrussVecEnv  # noqa: E402
from codesign.policy_net import Agent  # noqa: E402
from codesign.ppo import layer_init, torch_generator  # noqa: E402
from codesign.tasks import get_task  # noqa: E402
from export.design_files import _channels_doc, channel_map  # noqa: E402
from export.onnx_export import export_policy  # noqa: E402
from export.policy import (  # noqa: E402
    PolicyFormatError,
    load_policy,
)
from sim.observation import observation_layout  # noqa: E402
from sim.truss import load_truss  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
SMALL = load_truss(ROOT / "examples" / "small.json")
SMALL_CHANNELS = np.array([0, 1, 2, 2, -1, 0, 1, 2, 2, 2, 2, 0, 1])
CONFIG = EnvConfig(control_period_s=1.0, episode_seconds=6.0, randomize=True)


def _doc() -> dict:
    cmap = channel_map(SMALL, SMALL_CHANNELS)
    return _channels_doc(SMALL, cmap.channels, cmap.contraction)


def _rollout_obs(seed: int, steps: int = 12, n: int = 16) -> np.ndarray:
    rng = np.random.default_rng(seed)
    env = TrussVecEnv(SMALL, SMALL_CHANNELS, get_task("forward"), n, CONFIG, seed=seed)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps - 1):
        obs, *_ = env.step(rng.integers(0, 8, n))
        out.append(obs)
    return np.concatenate(out)


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Agent, Path, np.ndarray]:
    """An agent with trained-like statistics and spread logits, exported once."""
    obs = _rollout_obs(1)
    gen = torch_generator(np.random.SeedSequence(7))
    agent = Agent(obs.shape[1], 8, 32, generator=gen)
    layer_init(agent.actor[-1], 1.0, gen)
    agent.obs_norm.update(torch.as_tensor(obs))
    path = tmp_path_factory.mktemp("policy") / "forward.onnx"
    export_policy(agent.actor_with_norm, path, SMALL, _doc(), "forward", 1.0, 6.0)
    return agent, path, obs


def test_onnx_matches_torch_on_real_rollout_observations(exported) -> None:
    agent, path, _ = exported
    obs = _rollout_obs(2, steps=24, n=16)  # 384 observations the stats have not seen
    with torch.no_grad():
        logits = agent.logits(torch.as_tensor(obs)).numpy()
        actions = agent.act_deterministic(torch.as_tensor(obs)).numpy()
    out = load_policy(path).run(obs)
    np.testing.assert_allclose(out["logits"], logits, atol=1e-5, rtol=0)
    np.testing.assert_array_equal(out["action"], actions)
    assert out["action"].dtype == np.int64
    np.testing.assert_array_equal(out["valves"], (actions[:, None] >> np.arange(3)) & 1)
    assert len(np.unique(actions)) > 3, "a constant policy would prove nothing"
    one = load_policy(path)(obs[5])
    assert one.shape == (3,) and one.dtype == bool


def test_onnx_checker_passes_and_batch_is_dynamic(exported) -> None:
    _, path, obs = exported
    model = onnx.load(str(path))
    onnx.checker.check_model(model, full_check=True)
    dim = model.graph.input[0].type.tensor_type.shape.dim
    assert dim[0].dim_param and dim[1].dim_value == obs.shape[1]
    policy = load_policy(path)
    for b in (1, 7, 100):
        assert policy(np.repeat(obs[:1], b, axis=0)).shape == (b, 3)


def test_metadata_round_trip(exported) -> None:
    _, path, _ = exported
    p = load_policy(path)
    assert p.task == "forward" and p.n_channels == 3
    assert p.control_period == 1.0 and p.episode_seconds == 6.0
    assert p.truss.hash == SMALL.hash
    np.testing.assert_array_equal(p.channels, SMALL_CHANNELS)
    assert p.channel_map.hash == channel_map(SMALL, SMALL_CHANNELS).hash
    assert p.observation_layout == observation_layout(SMALL)
    assert p.metadata["format"] == "truss-policy/1"
    assert "bit i" in p.metadata["bit_order"]
    assert {"torch", "onnx", "truss-toolkit"} <= set(p.producer)


def _rewrite(src: Path, dst: Path, **changes: str | None) -> Path:
    model = onnx.load(str(src))
    props = {p.key: p.value for p in model.metadata_props}
    for k, v in changes.items():
        if v is None:
            props.pop(k, None)
        else:
            props[k] = v
    del model.metadata_props[:]
    onnx.helper.set_model_props(model, props)
    dst.write_bytes(model.SerializeToString())
    return dst


def test_wrong_version_and_foreign_files_are_refused(exported, tmp_path: Path) -> None:
    _, path, _ = exported
    v2 = _rewrite(path, tmp_path / "v2.onnx", format="truss-policy/2")
    with pytest.raises(PolicyFormatError, match="unsupported policy version 'truss-policy/2'"):
        load_policy(v2)
    bare = _rewrite(path, tmp_path / "bare.onnx", format=None)
    with pytest.raises(PolicyFormatError, match="not a truss-policy file"):
        load_policy(bare)
    other = _rewrite(path, tmp_path / "other.onnx", format="imagenet/1")
    with pytest.raises(PolicyFormatError, match="not a truss-policy file"):
        load_policy(other)
    missing = _rewrite(path, tmp_path / "missing.onnx", truss=None)
    with pytest.raises(PolicyFormatError, match="missing truss"):
        load_policy(missing)
    text = tmp_path / "notes.onnx"
    text.write_text("this is not a model\n")
    with pytest.raises(PolicyFormatError, match="corrupted or not an ONNX model"):
        load_policy(text)
    with pytest.raises(PolicyFormatError, match="file not found"):
        load_policy(tmp_path / "absent.onnx")


def test_corrupted_files_are_refused(exported, tmp_path: Path) -> None:
    agent, path, _ = exported
    blob = path.read_bytes()
    cut = tmp_path / "cut.onnx"
    cut.write_bytes(blob[: len(blob) // 2])
    with pytest.raises(PolicyFormatError, match="corrupted"):
        load_policy(cut)
    weight = agent.actor[2].weight.detach().numpy().astype(np.float32).tobytes()
    at = blob.find(weight)
    assert at > 0, "the weight's bytes are stored raw in the file"
    flipped = bytearray(blob)
    flipped[at + 17] ^= 0x40
    bad = tmp_path / "flipped.onnx"
    bad.write_bytes(bytes(flipped))
    with pytest.raises(PolicyFormatError, match="checksum does not match"):
        load_policy(bad)


def test_mismatched_metadata_is_refused(exported, tmp_path: Path) -> None:
    _, path, _ = exported
    table = load_truss(ROOT / "examples" / "table.json")
    wrong_hash = _rewrite(path, tmp_path / "hash.onnx", truss_hash=table.hash)
    with pytest.raises(PolicyFormatError, match="embedded truss has hash"):
        load_policy(wrong_hash)
    doc = _doc()
    doc["channels"] = [0] * len(doc["channels"])
    bad_map = _rewrite(path, tmp_path / "map.onnx", channel_map=json.dumps(doc))
    with pytest.raises(PolicyFormatError, match="channel_map"):
        load_policy(bad_map)
    chans = _rewrite(path, tmp_path / "chans.onnx", n_channels="6")
    with pytest.raises(PolicyFormatError, match="n_channels is 6"):
        load_policy(chans)
    layout = observation_layout(SMALL)
    layout["size"] += 1
    lay = _rewrite(path, tmp_path / "layout.onnx", observation_layout=json.dumps(layout))
    with pytest.raises(PolicyFormatError, match="observation layout: size"):
        load_policy(lay)


def test_committed_small_policy_matches_its_golden_rows() -> None:
    golden = json.loads((DATA / "small_policy_golden.json").read_text())
    p = load_policy(DATA / "small_policy.onnx")
    assert p.truss.hash == SMALL.hash and p.task == golden["task"]
    out = p.run(np.array(golden["observations"], dtype=np.float32))
    np.testing.assert_allclose(out["logits"], golden["logits"], atol=1e-5, rtol=0)
    np.testing.assert_array_equal(out["action"], golden["actions"])
    np.testing.assert_array_equal(out["valves"], np.array(golden["valves"], dtype=bool))


def test_loader_runs_without_torch() -> None:
    code = textwrap.dedent(
        f"""
        import json, sys
        for name in ("torch", "onnx", "codesign", "gymnasium"):
            sys.modules[name] = None
        import numpy as np
        from export.policy import load_policy
        p = load_policy({str(DATA / "small_policy.onnx")!r})
        g = json.load(open({str(DATA / "small_policy_golden.json")!r}))
        out = p.run(np.array(g["observations"], dtype=np.float32))
        assert (out["action"] == np.array(g["actions"])).all()
        assert (out["valves"] == np.array(g["valves"], dtype=bool)).all()
        assert "torch" not in sys.modules or sys.modules["torch"] is None
        print("ok", len(g["actions"]))
        """
    )
    res = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("ok 48")
    blocked = subprocess.run(
        [sys.executable, "-c", "import sys; sys.modules['torch'] = None; import torch"],
        capture_output=True,
        text=True,
    )
    assert blocked.returncode != 0, "the torch block must actually block"


def test_default_control_period_splits_the_step_finer_for_postures() -> None:
    from codesign.commands.train import default_control_period

    assert default_control_period(3.0) == 1.0
    assert default_control_period(3.0, pose=True) == 0.25
    assert default_control_period(0.5) == 0.5
    assert default_control_period(2.5, pose=True) == 0.25
    assert default_control_period(0.2, pose=True) == 0.2


def test_trained_policy_exports_and_matches_torch_without_torch(tmp_path: Path) -> None:
    """End to end: `train` (2 updates) -> `export` -> loader in a torch-free process."""
    from click.testing import CliRunner

    from codesign.cli import cli
    from export.design_files import Sequence, save_channels, save_sequences

    cmap = channel_map(SMALL, SMALL_CHANNELS)
    pattern = np.array([[1, 0, 1], [0, 1, 0], [1, 1, 1], [0, 0, 0]], dtype=bool)
    save_channels(tmp_path / "channels.json", SMALL, cmap)
    save_sequences(
        tmp_path / "sequences.json", SMALL, cmap, {"lower": Sequence(pattern, 12.0, 3.0)}
    )
    runner = CliRunner()
    args = [
        "train",
        str(tmp_path),
        "--task",
        "lower",
        "--updates",
        "2",
        "--truss",
        str(ROOT / "examples" / "small.json"),
    ]
    res = runner.invoke(cli, args, catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert (tmp_path / "train_lower.ckpt").is_file() and (tmp_path / "train_lower.rrd").is_file()
    again = runner.invoke(cli, args, catch_exceptions=False)
    assert "resuming" in again.output and "at update 2/2" in again.output
    other = runner.invoke(cli, [*args, "--expert", "rollout"])  # a posture's default: sequence
    assert other.exit_code != 0 and "expert='sequence', not 'rollout'" in other.output
    table = runner.invoke(
        cli,
        [
            "evaluate",
            str(tmp_path),
            "--task",
            "lower",
            "--episodes",
            "6",
            "--truss",
            str(ROOT / "examples" / "small.json"),
        ],
        catch_exceptions=False,
    )
    assert table.exit_code == 0, table.output
    for cell in ("open-loop nominal", "policy perturbed", "objective (m)", "drop_m (m)", "+-"):
        assert cell in table.output
    met = next(line for line in table.output.splitlines() if line.startswith("goal met"))
    cells = met.split()[2:]  # nominal: met or missed; perturbed: the share of the 6 worlds
    assert cells[0] in ("met", "missed") and cells[1] in ("met", "missed")
    assert all(c in {f"{k / 6:.0%}" for k in range(7)} for c in cells[2:]), met
    onnx_path = tmp_path / "lower.onnx"
    res = runner.invoke(
        cli,
        [
            "export",
            str(tmp_path),
            "--task",
            "lower",
            "--out",
            str(onnx_path),
            "--truss",
            str(ROOT / "examples" / "small.json"),
        ],
        catch_exceptions=False,
    )
    assert res.exit_code == 0, res.output
    from codesign.design_folder import env_config, load_design
    from codesign.policy_eval import run_episodes
    from codesign.policy_files import load_policy_file

    design = load_design(tmp_path, str(ROOT / "examples" / "small.json"))
    agent, meta = load_policy_file(tmp_path / "policy_lower.pt", design, "lower")
    assert meta["control_period_s"] == 0.25  # a posture's default: the 3 s step in 12
    # the trained agent is anchored: from the nominal start it replays the sequence exactly
    task = get_task("lower")
    last, _ = load_policy_file(tmp_path / "train_lower.last.pt", design, "lower")
    assert last.anchor is not None and bool(last.anchor.active)
    nominal = env_config(design, task, False, control_period_s=0.25)
    trained = run_episodes(design, task, nominal, 1, 0, last)[1]
    replay = run_episodes(design, task, env_config(design, task, False), 1, 0, None)[1]
    np.testing.assert_array_equal(trained.trajectory().positions, replay.trajectory().positions)
    obs = _rollout_obs(9, steps=8, n=8)
    with torch.no_grad():
        expect = agent.act_deterministic(torch.as_tensor(obs)).numpy()
    np.save(tmp_path / "obs.npy", obs)
    code = textwrap.dedent(
        f"""
        import sys
        sys.modules["torch"] = None
        import numpy as np
        from export.policy import load_policy
        p = load_policy({str(onnx_path)!r})
        print(" ".join(map(str, p.run(np.load({str(tmp_path / "obs.npy")!r}))["action"])))
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    np.testing.assert_array_equal(np.array(out.stdout.split(), dtype=np.int64), expect)
