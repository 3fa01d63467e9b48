"""Trials whose results do not depend on how they were batched or resumed, and episode listings that
name a damaged file and list the rest."""

from __future__ import annotations

import argparse
import json
import struct
from pathlib import Path

import numpy as np
import pytest
import torch

from trtm_bench.cloth.templates import square
from trtm_bench.manip.observe import GroundTruthSource
from trtm_bench.manip.policies import RandomPairPolicy


@pytest.fixture(scope="module")
def template():
    return square()


@pytest.fixture
def one_thread():
    """torch on one thread, as the trials run it (`manip.pipeline`), for the test's length."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _cloths(template, n: int) -> np.ndarray:
    """`n` flat cloths on the table, each turned and shifted its own way: `[n, V, 3]` m."""
    out = []
    for b in range(n):
        yaw = 0.4 * b
        c, s = np.cos(yaw), np.sin(yaw)
        x = template.vertices_rest @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]).T
        out.append(x + [0.01 * b, -0.02 * b, 0.002])
    return np.stack(out)


def _streams(n: int) -> list[np.random.Generator]:
    return [np.random.default_rng([5, b]) for b in range(n)]


# ---------------------------------------------------------------------------------------------
# every random draw of a trial from its own stream
# ---------------------------------------------------------------------------------------------
def test_sensor_noise_of_each_cloth_comes_from_its_own_stream(template):
    x = _cloths(template, 3)
    source = GroundTruthSource(template, image_px=48)
    together = source(x, _streams(3))
    clean = GroundTruthSource(template, image_px=48, noise=None)(x, _streams(3))
    assert not np.array_equal(together.depth_u8, clean.depth_u8)  # the noise is there
    for b in range(3):
        alone = source(x[b:b + 1], [_streams(3)[b]])
        np.testing.assert_array_equal(together.depth_u8[b], alone.depth_u8[0])


def test_random_pairs_and_vcd_samples_of_each_cloth_come_from_its_own_stream(template, one_thread):
    from trtm_bench.manip.vcd import ParticleDynamics, VCDPlanner

    x = _cloths(template, 3)
    source = GroundTruthSource(template, image_px=48, noise=None)
    view = source(x, _streams(3))
    alone = [source(x[b:b + 1], _streams(1)) for b in range(3)]
    random_pair = RandomPairPolicy(template)
    together = random_pair.choose(view, _streams(3))
    for b in range(3):
        one = random_pair.choose(alone[b], [_streams(3)[b]])[0]
        assert one.pair == together[b].pair
    torch.manual_seed(0)
    vcd = VCDPlanner(ParticleDynamics(), n_samples=4, chunk=2)
    together = vcd.choose(view, _streams(3))
    for b in range(3):
        one = vcd.choose(alone[b], [_streams(3)[b]])[0]
        np.testing.assert_array_equal(one.picks, together[b].picks)


def test_networks_see_each_cloth_as_if_it_were_alone(template, one_thread):
    """The value network's values and the GNN's mesh of a cloth do not depend on the cloths beside it."""
    from trtm_bench.model.configs import CONFIGS
    from trtm_bench.manip.observe import ReconstructionSource
    from trtm_bench.manip.value_net import FlingValueNet, ValueNetPolicy, network_input
    from trtm_bench.model.gnn import TemplateGNN

    x = _cloths(template, 3)
    view = GroundTruthSource(template)(x, _streams(3))
    torch.manual_seed(0)
    policy = ValueNetPolicy(FlingValueNet())
    images = network_input(view, policy.cfg)
    values = policy.values(images)
    together = policy.choose(view, _streams(3))
    for b in range(3):
        np.testing.assert_array_equal(policy.values(images[b:b + 1])[0], values[b])
        alone = GroundTruthSource(template)(x[b:b + 1], [_streams(3)[b]])
        one = policy.choose(alone, _streams(1))[0]
        assert one.info == together[b].info
        np.testing.assert_array_equal(one.picks, together[b].picks)
    torch.manual_seed(0)
    source = ReconstructionSource(TemplateGNN(CONFIGS["tiny"], template), template, test_rotations=2)
    together = source(x, _streams(3))
    for b in range(3):
        np.testing.assert_array_equal(source(x[b:b + 1], [_streams(3)[b]]).vertices[0], together.vertices[b])


def test_trials_give_the_same_result_files_at_any_batch_and_after_a_resume(tmp_path, template):
    """Random pairs on noised views: 2 trials one by one (batch 1), together (batch 2), and 1 then
    resumed to 2 (batch 4) give the same bytes; the recorded seed reruns a trial alone."""
    from trtm_bench.cloth.params import StepParams
    from trtm_bench.cloth.simulator import ClothSimulator
    from trtm_bench.manip.trials import TRIAL_SEED_BASE, TrialSpec, run_trials

    sim = ClothSimulator(template, step=StepParams(substeps=2))  # the draws are tested, not the physics
    source, policy = GroundTruthSource(template, image_px=64), RandomPairPolicy(template)

    def run(out: Path, count: int, batch: int, seed: int = 0) -> dict[str, bytes]:
        spec = TrialSpec("dual-arm", "random", "triangle", tiers=("drag",), count=count, batch=batch, seed=seed,
                         writers=(), robot=False)
        run_trials(spec, out, source, policy, sim=sim, progress=False)
        files = {p.name: p.read_bytes() for p in sorted((out / "results" / "drag").glob("*.json"))}
        return files | {"trials.csv": (out / "trials.csv").read_bytes()}

    together = run(tmp_path / "b2", 2, 2)
    assert len(together) == 3
    assert run(tmp_path / "b1", 2, 1) == together
    run(tmp_path / "resumed", 1, 4)
    assert run(tmp_path / "resumed", 2, 4) == together
    row = json.loads(together["00001.json"])
    alone = run(tmp_path / "alone", 1, 1, seed=row["seed"] - TRIAL_SEED_BASE)
    assert json.loads(alone["00000.json"]) == {**row, "index": 0}


# ---------------------------------------------------------------------------------------------
# episodes: a damaged file is named, the rest listed
# ---------------------------------------------------------------------------------------------
def _first_chunk(data: bytes) -> tuple[int, int, int]:
    """(offset of the stored CRC, start, end of the compressed records) of the file's first Chunk record."""
    offset = 8  # the magic
    while offset + 9 <= len(data):
        opcode, length = data[offset], struct.unpack_from("<Q", data, offset + 1)[0]
        if opcode == 0x06:  # Chunk: start, end time, uncompressed size (u64), crc (u32), compression, records
            body = offset + 9
            crc = body + 24
            name_len = struct.unpack_from("<I", data, crc + 4)[0]
            records = crc + 8 + name_len
            n = struct.unpack_from("<Q", data, records)[0]
            return crc, records + 8, records + 8 + n
        offset += 9 + length
    raise AssertionError("no chunk in the file")


def _episodes(root: Path) -> None:
    from trtm_bench.log import Episode

    for name in ("a", "b"):
        with Episode(root / "flat" / name, writers=("mcap",), metadata={"trial": name}) as ep:
            for step in range(3):
                ep.metrics(step, 0.1 * step, {"coverage": 0.5 + 0.1 * step})


def _listing(root: Path, capsys, *extra: str) -> tuple[int, str, str]:
    from trtm_bench.log.cli import register

    parser = argparse.ArgumentParser(prog="trtm-bench")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["episodes", str(root), *extra])
    code = args.func(args)
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("damage", ["chunk data", "chunk crc", "chunk data, no footer"])
def test_a_damaged_episode_is_named_and_the_rest_listed(tmp_path, capsys, damage):
    from trtm_bench.log.episodes import list_episodes

    root = tmp_path / "trials"
    _episodes(root)
    bad = root / "flat" / "b.mcap"
    data = bytearray(bad.read_bytes())
    crc, start, end = _first_chunk(bytes(data))
    data[crc if damage == "chunk crc" else (start + end) // 2] ^= 0xFF
    if damage.endswith("no footer"):  # a truncated file whose whole chunk is damaged: damage, not truncation
        data = data[:end + 1]
    bad.write_bytes(bytes(data))

    table = list_episodes(root)
    assert table["episode"].tolist() == ["flat/a", "flat/b"]
    assert table["status"].tolist() == ["complete", "unreadable"]
    assert table["steps"].tolist() == [3, 0]
    assert table["coverage"].iloc[0] == pytest.approx(0.7)
    assert str(bad) in table["problem"].iloc[1] and "unreadable MCAP record" in table["problem"].iloc[1]
    if damage == "chunk crc":
        assert "crc validation failed" in table["problem"].iloc[1]

    csv = tmp_path / "episodes.csv"
    code, out, err = _listing(root, capsys, "--csv", str(csv))
    assert code == 1  # a damaged file is an error of the listing; the rest are still listed
    assert "flat/a" in out and "complete" in out and "0.7" in out and "flat/b" in out and "unreadable" in out
    assert f"unreadable episode: {bad}: unreadable MCAP record" in err and "1 of 2 episodes unreadable" in err
    assert csv.read_text().splitlines()[0] == "episode,status,steps,coverage,problem"


def test_a_listing_of_sound_episodes_exits_0_and_the_help_says_when_it_does_not(tmp_path, capsys):
    root = tmp_path / "trials"
    _episodes(root)
    code, out, err = _listing(root, capsys)
    assert code == 0 and "unreadable" not in out and not err
    with pytest.raises(SystemExit):
        _listing(root, capsys, "--help")
    assert "1 when any is unreadable" in " ".join(capsys.readouterr().out.split())
