"""The paper's CAE-LSTM: Table I's shapes, training on recorded episodes, the checkpoint, and the
learned policy acting from sensors alone, in-process and as a replica over zenoh.

The episodes are short expert runs kept whatever their outcome (``keep="all"``): these tests check
the learning machinery, not knotting success (docs/learning.md)."""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

from knotlab import robot as rb
from knotlab.bus import Bus
from knotlab.config import load_settings
from knotlab.directory import ServiceDirectory
from knotlab.evaluate import run_collect
from knotlab.messages import Observation, PolicyStep, TrialSpec
from knotlab.policy.base import make_policy
from knotlab.policy.cae_lstm import (
    MAX_LOADED_CHECKPOINTS,
    CaeLstmPolicy,
    CheckpointError,
    load_checkpoint,
    loaded_checkpoints,
)
from knotlab.policy.cae_lstm_model import CAE, CONFIGS, Scaler, StepLSTM
from knotlab.policy.cae_lstm_train import TrainingError, TrainSettings, load_episodes, train
from knotlab.recorder.episode import EpisodeReader
from knotlab.trial_client import run_trial_over_bus

from conftest import PY, Procs, stack_env, untrained_checkpoint, wait_until

QUICK = TrainSettings(config="small", cae_epochs=6, lstm_epochs=150, keep="all", seed=3)


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demos")
    template = TrialSpec("t", knot="overhand", pattern=1, max_steps=8)
    report = run_collect(template, "expert", out, trials=2, keep="all", seed=20000)
    assert report.kept == 2
    return out


@pytest.fixture(scope="module")
def model(demos: Path, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("model")
    return out, train(demos, out, QUICK)


def test_the_paper_config_is_table_one() -> None:
    cfg = CONFIGS["paper"]
    cae, lstm = CAE(cfg), StepLSTM(cfg)
    convs = [m for m in cae.encoder.modules() if isinstance(m, torch.nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size, c.stride, c.padding) for c in convs] == [
        (32, (6, 6), (2, 2), (1, 1)),
        (64, (6, 6), (2, 2), (1, 1)),
        (128, (6, 6), (2, 2), (1, 1)),
    ]
    linears = [m.out_features for m in cae.modules() if isinstance(m, torch.nn.Linear)]
    assert linears == [1000, 30, 1000, 128 * 14 * 14]
    deconvs = [m.out_channels for m in cae.decoder.modules() if isinstance(m, torch.nn.ConvTranspose2d)]
    assert deconvs == [64, 32, 3]
    assert sum(isinstance(m, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d)) for m in cae.modules()) == 9
    cae.eval()
    with torch.no_grad():
        features, recon = cae(torch.rand(2, 3, 128, 128))
    assert features.shape == (2, 30) and recon.shape == (2, 3, 128, 128)
    assert float(recon.min()) >= 0.0 and float(recon.max()) <= 1.0
    assert (lstm.lstm.input_size, lstm.lstm.hidden_size, lstm.lstm.num_layers) == (45, 250, 1)
    with torch.no_grad():
        out, (h, c) = lstm(torch.zeros(1, 5, 45))
    assert out.shape == (1, 5, 45) and h.shape == (1, 1, 250) and float(out.abs().max()) <= 1.0


def test_the_scaler_maps_the_data_range_into_minus_one_to_one() -> None:
    data = np.array([[0.0, 5.0, 2.0], [10.0, 5.0, 4.0], [5.0, 5.0, 3.0]])
    s = Scaler.fit(data, margin=0.0)
    scaled = s.scale(data)
    assert np.allclose(scaled[:, 0], [-1, 1, 0]) and np.allclose(scaled[:, 1], 0.0)  # a constant maps to 0
    assert np.allclose(s.unscale(scaled)[:, [0, 2]], data[:, [0, 2]])
    wide = Scaler.fit(data)  # the default margin keeps the data strictly inside (-1, 1)
    assert np.abs(wide.scale(data)[:, 0]).max() < 1.0


def test_the_cae_reads_a_frame_the_same_to_the_last_bit_whatever_its_memory_layout() -> None:
    # a replica gets its frames decoded from the bus, a worker in process straight from the world:
    # one frame in two memory layouts must give bit-equal features, or the two paths' commands part
    # (by 2.5e-7 rad at the first step, session 15) and the rope's chaos turns that into other verdicts
    from knotlab.policy.cae_lstm_model import images_to_tensor

    torch.manual_seed(0)
    cae = CAE(CONFIGS["small"]).eval()
    image = np.random.default_rng(0).integers(0, 256, (128, 128, 3), dtype=np.uint8)
    one = image[None]  # as the policy batches its observation: numpy gives the new axis stride 0
    planar = np.ascontiguousarray(image.transpose(2, 0, 1)).transpose(1, 2, 0)[None]  # copied by np.require
    rgba = np.zeros((1, 128, 128, 4), np.uint8)
    rgba[..., :3] = image  # an RGBA buffer's RGB view, as a renderer hands it over
    with torch.no_grad():
        ref = cae.encode(images_to_tensor(one))
        for other in (planar, rgba[..., :3], one.copy()):
            assert np.array_equal(images_to_tensor(other).numpy(), images_to_tensor(one).numpy())
            assert torch.equal(cae.encode(images_to_tensor(other)), ref)


def test_training_lowers_both_losses_and_writes_a_self_describing_checkpoint(demos, model) -> None:
    out, meta = model
    t = meta["training"]
    assert t["cae_loss"][-1] < t["cae_loss"][0] and t["lstm_loss"][-1] < t["lstm_loss"][0]
    saved = json.loads((out / "config.json").read_text())
    assert saved["model_id"] == meta["model_id"] and saved["model_id"].startswith("cae-lstm-small-")
    assert saved["data"]["episodes"] == 2 and saved["data"]["steps"] == load_episodes(demos, "all").steps
    assert saved["data"]["digest"] == load_episodes(demos, "all").digest and saved["data"]["keep"] == "all"
    assert len(saved["scaler"]["low"]) == 45 and saved["training"]["config"] == "small"
    assert (out / "training.png").stat().st_size > 1000
    assert (out / "model.safetensors").stat().st_size < 5_000_000  # the shipped default must stay a few MB
    # same data, same settings, same seed: the same weights
    again = train(demos, out.parent / "again", QUICK)
    assert again["model_id"] == meta["model_id"]


def test_the_policy_acts_from_camera_joints_and_proximity_alone(demos, model) -> None:
    out, meta = model
    policy = make_policy("cae-lstm", out)
    assert isinstance(policy, CaeLstmPolicy) and not policy.privileged and policy.model_id == meta["model_id"]
    reader = EpisodeReader(next(demos.glob("*.mcap")))
    steps = list(reader.steps())
    spec = TrialSpec("learned", knot="overhand", pattern=1)
    policy.reset(spec)
    commands = []
    for s in steps[:4]:
        obs = Observation("learned", s.step, s.sim_time_s, s.joints, s.proximity, s.image)
        commands.append(policy.act(obs))
    assert all(c.targets.shape == (14,) and np.isfinite(c.targets).all() for c in commands)
    assert all((c.targets >= rb.JOINT_LOWER).all() and (c.targets <= rb.JOINT_UPPER).all() for c in commands)
    assert policy.hidden_state().shape == (CONFIGS["small"].lstm_hidden,)
    # the recurrent state carries over within a trial and is zero again after a reset (h0 = 0)
    policy.reset(spec)
    first = policy.act(Observation("learned", 0, 0.0, steps[0].joints, steps[0].proximity, steps[0].image))
    assert np.array_equal(first.targets, commands[0].targets)
    again = policy.act(Observation("learned", 0, 0.0, steps[0].joints, steps[0].proximity, steps[0].image))
    assert not np.array_equal(again.targets, first.targets)
    # it acts as long as the longest demonstration and a tenth more, then says done (holding still)
    longest = max(len(list(EpisodeReader(f).steps())) for f in demos.glob("*.mcap"))
    assert json.loads((out / "config.json").read_text())["data"]["longest_steps"] == longest
    assert policy.horizon == math.ceil(longest * 1.1)
    policy.reset(spec)
    obs = Observation("learned", 0, 0.0, steps[0].joints, steps[0].proximity, steps[0].image)
    done = [policy.act(obs).done for _ in range(policy.horizon + 1)]
    assert done == [False] * policy.horizon + [True]


def test_no_input_tells_the_model_the_knot_the_pattern_or_the_rope(demos, model) -> None:
    # the spec's names differ, the observations do not: the commands are the same to the last bit
    # (the model must tell the knot, the pattern and the rope from the image, as in the paper)
    steps = list(EpisodeReader(next(demos.glob("*.mcap"))).steps())[:5]
    runs = []
    for spec in (
        TrialSpec("a", knot="overhand", pattern=1, rope="red-blue", seed=1000),
        TrialSpec("b", knot="bowknot", rope="white", seed=1000),
        TrialSpec("c", knot="overhand", pattern=3, rope="white", rope_rgb=[0.2, 0.8, 0.2], seed=1000),
    ):
        policy = CaeLstmPolicy(model[0])
        policy.reset(spec)
        runs.append(
            [
                policy.act(
                    Observation(spec.trial_id, s.step, s.sim_time_s, s.joints, s.proximity, s.image)
                ).targets
                for s in steps
            ]
        )
    for other in runs[1:]:
        for a, b in zip(runs[0], other, strict=True):
            np.testing.assert_array_equal(a, b)


def test_bad_checkpoints_and_data_are_refused_by_name(demos, model, tmp_path) -> None:
    out, _ = model
    with pytest.raises(CheckpointError, match="config.json is missing"):
        load_checkpoint(tmp_path / "nowhere")
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "model.safetensors").write_bytes((out / "model.safetensors").read_bytes()[:1000])
    (broken / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="config.json is not JSON"):
        load_checkpoint(broken)
    meta = json.loads((out / "config.json").read_text())
    (broken / "config.json").write_text(json.dumps({**meta, "format": "something/9"}))
    with pytest.raises(CheckpointError, match="format"):
        load_checkpoint(broken)
    (broken / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="model.safetensors is not a safetensors file"):
        load_checkpoint(broken)
    (broken / "model.safetensors").write_bytes((out / "model.safetensors").read_bytes())
    (broken / "config.json").write_text(json.dumps({**meta, "model": {**meta["model"], "fc_hidden": 64}}))
    with pytest.raises(CheckpointError, match="does not fit its config.json"):
        load_checkpoint(broken)

    # the joints in another order than the world's, or no order kept at all: refused by name
    layout = meta["layout"]
    swapped = [layout["joint_names"][1], layout["joint_names"][0], *layout["joint_names"][2:]]
    (broken / "config.json").write_text(json.dumps({**meta, "layout": {**layout, "joint_names": swapped}}))
    with pytest.raises(
        CheckpointError, match="joint order is not the world's .joint 0 is 'left_shoulder_lift'"
    ):
        load_checkpoint(broken)
    (broken / "config.json").write_text(json.dumps({**meta, "layout": {**layout, "joint_names": None}}))
    with pytest.raises(CheckpointError, match="names no joint order"):
        load_checkpoint(broken)

    with pytest.raises(TrainingError, match="no successful complete episodes"):
        load_episodes(demos, "success")  # the expert's short runs did not knot
    with pytest.raises(TrainingError, match="not a folder"):
        load_episodes(tmp_path / "nothing", "all")
    with pytest.raises(TrainingError, match="config"):
        TrainSettings(config="huge")


def test_an_lstm_can_be_trained_on_another_checkpoints_cae(demos, model, tmp_path) -> None:
    # cae_from: the CAE taken bit for bit (only the LSTM is trained), its origin written down; a
    # CAE of another config, or a folder that is no checkpoint, refused by name
    out, meta = model
    settings = TrainSettings(**{**QUICK.__dict__, "cae_from": str(out), "joint_weight": 3.0, "seed": 4})
    reused = train(demos, tmp_path / "reused", settings)
    _, cae_a, lstm_a, _ = load_checkpoint(out)
    _, cae_b, lstm_b, _ = load_checkpoint(tmp_path / "reused")
    for (name, a), b in zip(cae_a.state_dict().items(), cae_b.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
    assert not all(torch.equal(a, b) for a, b in zip(lstm_a.parameters(), lstm_b.parameters(), strict=True))
    t = reused["training"]
    assert t["cae_from_model_id"] == meta["model_id"] and t["joint_weight"] == 3.0
    assert t["cae_loss"] == meta["training"]["cae_loss"]
    with pytest.raises(TrainingError, match="cae_from: .* 'small' config"):
        train(demos, tmp_path / "paper", TrainSettings(**{**settings.__dict__, "config": "paper"}))
    with pytest.raises(TrainingError, match="cae_from: .*config.json is missing"):
        train(demos, tmp_path / "none", TrainSettings(**{**settings.__dict__, "cae_from": str(tmp_path)}))
    with pytest.raises(TrainingError, match="joint_weight"):
        TrainSettings(joint_weight=0.0)


def test_a_process_loads_each_checkpoint_folder_once_and_keeps_a_few(tmp_path) -> None:
    folders = [tmp_path / f"m{i}" for i in range(MAX_LOADED_CHECKPOINTS + 1)]
    ids = [untrained_checkpoint(f, seed=i)["model_id"] for i, f in enumerate(folders)]
    a, b, a_again = CaeLstmPolicy(folders[0]), CaeLstmPolicy(folders[1]), CaeLstmPolicy(folders[0])
    assert a_again.cae is a.cae and a_again.lstm is a.lstm  # not loaded again for the next trial
    assert b.cae is not a.cae and (a.model_id, b.model_id) == (ids[0], ids[1])
    newest = [CaeLstmPolicy(folder) for folder in folders[1:]][-1]  # one folder more than are kept
    assert str(folders[0].resolve()) not in loaded_checkpoints()  # the least recently used went
    assert len(loaded_checkpoints()) == MAX_LOADED_CHECKPOINTS
    assert CaeLstmPolicy(folders[0]).cae is not a.cae and CaeLstmPolicy(folders[-1]).cae is newest.cae


@pytest.fixture
def replica_stack(tmp_path, model) -> Iterator[tuple[Bus, ServiceDirectory]]:
    env = stack_env(tmp_path, KNOTLAB_COMMAND_TIMEOUT_S="5", KNOTLAB_MODEL_DIR=str(model[0]))
    procs = Procs()
    router = Bus(load_settings(env), service="router", mode="router", connect=[])
    for module in ("knotlab.sim.service", "knotlab.policy.service"):
        procs.start([PY, "-m", module], env)
    bus = Bus(load_settings(env), service="client")
    directory = ServiceDirectory(bus)
    try:
        assert directory.wait_for(lambda live: {s.kind for s in live} >= {"sim", "policy"}, 40)
        yield bus, directory
    finally:
        directory.close()
        bus.close()
        procs.cleanup()
        router.close()


def test_a_learned_replica_drives_a_sim_over_the_bus(replica_stack, model) -> None:
    bus, directory = replica_stack
    sim, policy = directory.live("sim")[0].sid, directory.live("policy")[0].sid
    spec = TrialSpec("learned-bus", knot="overhand", pattern=1, seed=7, max_steps=4, policy="cae-lstm")
    steps = bus.subscribe_fifo(bus.keys.trial(spec.trial_id, "policy"), 64)
    result = run_trial_over_bus(bus, spec, sim, policy, timeout_s=120)
    assert result.error == "" and result.steps == 4
    seen: list[PolicyStep] = []

    def drain() -> bool:
        while (sample := steps.try_recv()) is not None:
            if (step := bus.decode(sample, PolicyStep)) is not None:
                seen.append(step)
        return len(seen) >= 4

    assert wait_until(drain, 5)
    steps.undeclare()
    assert len(seen) >= 4 and all(s.model_id == model[1]["model_id"] for s in seen)
    assert all(s.hidden.shape == (CONFIGS["small"].lstm_hidden,) for s in seen)


def test_an_observation_the_replica_cannot_read_ends_only_its_trial_with_the_reason(
    replica_stack, model
) -> None:
    # a frame whose image is the wrong shape arrives for a running trial: the replica drops it,
    # answers the trial with an error command, the sim ends it unjudged naming why, and the same
    # replica then serves the next trial to its end
    import threading

    bus, directory = replica_stack
    sim, policy = directory.live("sim")[0].sid, directory.live("policy")[0].sid
    spec = TrialSpec("learned-broken", knot="overhand", pattern=1, seed=7, max_steps=40, policy="cae-lstm")
    seen = bus.subscribe_fifo(bus.keys.trial(spec.trial_id, "cmd"), 256)
    out: list = []
    runner = threading.Thread(target=lambda: out.append(run_trial_over_bus(bus, spec, sim, policy, 120)))
    runner.start()

    def running() -> bool:
        return seen.try_recv() is not None  # the replica answers the sim's observations

    assert wait_until(running, 60)
    small = Observation(spec.trial_id, 999, 0.0, image=np.zeros((64, 64, 3), dtype=np.uint8))
    bus.publish(bus.keys.trial(spec.trial_id, "obs"), small)
    runner.join(120)
    seen.undeclare()
    assert out, "the trial did not end"
    result = out[0]
    assert not result.success and result.steps < 40, result
    assert result.reason.startswith("policy_error: observation dropped: bad_shape"), result.reason
    assert "Observation.image: shape (64, 64, 3)" in result.reason
    after = TrialSpec("learned-after", knot="overhand", pattern=1, seed=7, max_steps=2, policy="cae-lstm")
    assert run_trial_over_bus(bus, after, sim, policy, timeout_s=120).error == ""


def test_an_image_of_the_wrong_shape_ends_an_in_process_trial_with_the_reason(model) -> None:
    from knotlab.inproc import run_trial
    from knotlab.sim.world import World

    class CroppedCamera:
        """The real world, its camera frames cut to 100 x 100 pixels."""

        def __init__(self, world: World):
            self._world = world

        def __getattr__(self, name):
            return getattr(self._world, name)

        def reset(self, spec):
            return self._crop(self._world.reset(spec))

        def step(self, cmd):
            return self._crop(self._world.step(cmd))

        @staticmethod
        def _crop(obs: Observation) -> Observation:
            obs.image = obs.image[:100, :100].copy()
            return obs

    world = World()
    try:
        spec = TrialSpec("cropped", knot="overhand", pattern=1, seed=7, max_steps=3)
        result = run_trial(CroppedCamera(world), CaeLstmPolicy(model[0]), spec)
    finally:
        world.close()
    assert not result.success and result.steps == 0
    assert result.reason == (
        "policy_error: PolicyError: observation of step 0: image uint8 (100, 100, 3), "
        "the CAE reads uint8 (128, 128, 3)"
    ), result.reason


def test_training_settings_are_the_papers_by_default() -> None:
    s = TrainSettings()
    assert (s.cae_epochs, s.lstm_epochs, s.batch, s.lr, s.keep) == (300, 20000, 24, 1e-3, "success")
    with pytest.raises(TrainingError, match="keep"):
        TrainSettings(keep="some")


def test_knotlab_train_explains_itself_and_refuses_bad_input_in_one_line(demos, tmp_path) -> None:
    import subprocess
    import sys

    knotlab = str(Path(sys.executable).parent / "knotlab")
    helped = subprocess.run([knotlab, "train", "--help"], capture_output=True, text=True, timeout=60)
    assert helped.returncode == 0 and "CAE-LSTM" in helped.stdout and "--lstm-epochs" in helped.stdout
    for args, says in (
        (["--data", str(tmp_path / "none"), "--out", str(tmp_path / "m")], "not a folder"),
        (["--data", str(demos), "--out", str(tmp_path / "m")], "no successful complete episodes"),
        (["--data", str(demos), "--out", str(tmp_path / "m"), "--config", "huge"], "config"),
    ):
        done = subprocess.run([knotlab, "train", *args], capture_output=True, text=True, timeout=120)
        assert done.returncode == 2 and says in done.stderr and "Traceback" not in done.stderr, done.stderr
    assert not (tmp_path / "m").exists()
    # a training whose log goes to a file (no terminal: no live bar) says how far it is in lines
    done = subprocess.run(
        [knotlab, "train", "--data", str(demos), "--out", str(tmp_path / "ok"), "--keep", "all"]
        + ["--cae-epochs", "2", "--lstm-epochs", "40"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert "train cae epoch 2/2" in done.stderr and "train lstm epoch 40/40" in done.stderr, done.stderr
    assert (tmp_path / "ok" / "model.safetensors").is_file()


def test_the_hidden_states_of_learned_trials_are_analysed_as_in_the_paper(demos, model, tmp_path) -> None:
    from knotlab.inproc import run_trial
    from knotlab.policy.hidden_pca import AnalysisError, analyse
    from knotlab.recorder.episode import EpisodeWriter
    from knotlab.sim.world import World

    world, policy = World(), make_policy("cae-lstm", model[0])
    episodes = tmp_path / "episodes"
    episodes.mkdir()
    for spec in (
        TrialSpec("pca-overhand", knot="overhand", pattern=1, seed=3, max_steps=6, policy="cae-lstm"),
        TrialSpec("pca-bow", knot="bowknot", rope="white", seed=4, max_steps=6, policy="cae-lstm"),
    ):
        with EpisodeWriter.create(episodes, spec.trial_id) as writer:
            run_trial(world, policy, spec, writer)
    summary = analyse([episodes], tmp_path / "pca")
    assert summary["episodes"] == 2 and summary["steps"] == 12 and summary["hidden_size"] == 100
    ratio = summary["explained_variance_ratio"]
    assert len(ratio) == 3 and ratio == sorted(ratio, reverse=True) and 0 < sum(ratio) <= 1.0001
    assert {e["condition"] for e in summary["per_episode"]} == {"overhand p1, red-blue", "bowknot, white"}
    assert (tmp_path / "pca" / "pca.png").stat().st_size > 1000
    assert json.loads((tmp_path / "pca" / "pca.json").read_text())["episodes"] == 2
    with pytest.raises(AnalysisError, match="has hidden states"):
        analyse([demos], tmp_path / "nothing")  # the expert has no recurrent state
    with pytest.raises(AnalysisError, match="no such file"):
        analyse([tmp_path / "missing.mcap"], tmp_path / "nothing")
