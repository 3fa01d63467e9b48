"""params.yaml through the typed layer (`trtm_bench.config`): the real file loads, bad files are refused
with the file and the dotted field named, and the per-profile values resolve as the stages read them."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from trtm_bench.config import ParamsError, load_params
from trtm_bench.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
PROFILES = ("smoke", "cpu", "paper")


def _real() -> dict:
    return yaml.safe_load((ROOT / "params.yaml").read_text())


def _write(tmp_path: Path, params: dict) -> Path:
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


def test_the_real_params_load():
    params = load_params(ROOT / "params.yaml")
    assert params.profile == params.profiles[params.base.profile]
    assert set(PROFILES) <= set(params.profiles)
    assert params.active(params.manip.counts) == params.manip.counts[params.base.profile]
    assert params.train.checkpoint == "data/models/reconstruction/best.pt"
    assert params.report.table1_variant in params.evaluate.variants


def _set(params: dict, dotted: str, value) -> None:
    *parents, last = dotted.split(".")
    for key in parents:
        params = params[key]
    params[last] = value


@pytest.mark.parametrize("dotted, value, message", [
    ("profiles.cpu.epochs", "x", "profiles.cpu.epochs: expected an integer, got 'x'"),
    ("train.augment", "yes", "train.augment: expected true or false, got 'yes'"),
    ("gap.n_sim.smoke", True, "gap.n_sim.smoke: expected an integer, got True"),
    ("gap.n_sim", 12, "gap.n_sim: expected a mapping of profile names \\(every profile\\) to an integer, got 12"),
    ("import_real.cloths", "shirt", "import_real.cloths: expected a list, each a string, got 'shirt'"),
    ("manip.rollout.variants", [{"stretch": "far"}], r"manip.rollout.variants\[0\].stretch: expected a number"),
    ("base.profile", "gpu", r"base.profile: expected one of the profiles \(smoke, cpu, paper\), got 'gpu'"),
    ("manip.counts", {"smoke": 1, "paper": 5}, r"manip.counts.cpu: missing \(expected an integer"),
    ("manip.tiers", {"smok": ["drag"]}, "manip.tiers.smok: not a profile"),
    ("report.table1_variant", "synthetic", "report.table1_variant: expected one of evaluate.variants"),
])
def test_a_bad_value_names_the_file_and_the_field(tmp_path, dotted, value, message):
    params = _real()
    _set(params, dotted, value)
    with pytest.raises(ParamsError, match=rf"^{re.escape(str(tmp_path / 'params.yaml'))}: {message}"):
        load_params(_write(tmp_path, params))


def test_a_missing_field_or_section_is_named(tmp_path):
    params = _real()
    del params["train"]["keypoint_weight"]
    with pytest.raises(ParamsError, match=r"params.yaml: train.keypoint_weight: missing \(expected a number\)"):
        load_params(_write(tmp_path, params))
    params = _real()
    del params["gap"]
    with pytest.raises(ParamsError, match=r"params.yaml: gap: missing"):
        load_params(_write(tmp_path, params))


def test_an_unknown_key_is_an_error(tmp_path):
    params = _real()
    params["gap"]["n_simm"] = 12
    with pytest.raises(ParamsError, match=r"params.yaml: gap: unknown key 'n_simm' \(expected some of .*n_sim"):
        load_params(_write(tmp_path, params))
    params = _real()
    params["profiles"]["cpu"]["epoch"] = 3
    with pytest.raises(ParamsError, match=r"params.yaml: profiles.cpu: unknown key 'epoch'"):
        load_params(_write(tmp_path, params))
    params = _real()
    params["trian"] = {}
    with pytest.raises(ParamsError, match=r"params.yaml: unknown key 'trian'"):
        load_params(_write(tmp_path, params))


def test_unreadable_files_are_params_errors(tmp_path):
    assert issubclass(ParamsError, InputError)
    with pytest.raises(ParamsError, match="nothing.yaml: cannot read"):
        load_params(tmp_path / "nothing.yaml")
    (tmp_path / "params.yaml").write_text("base: [1\n")
    with pytest.raises(ParamsError, match="params.yaml: not valid YAML"):
        load_params(tmp_path / "params.yaml")


@pytest.mark.parametrize("profile", PROFILES)
def test_profile_values_resolve_as_the_dict_readers_do(tmp_path, profile):
    from trtm_bench.manip.params import stage_params
    from trtm_bench.model.train import train_config_from_params

    raw = _real()
    raw["base"]["profile"] = profile
    path = _write(tmp_path, raw)
    params, by_hand = load_params(path), stage_params(str(path))
    assert train_config_from_params(params) == train_config_from_params(raw)
    assert params.active(params.manip.counts) == by_hand["count"]
    assert vars(params.active(params.manip.baselines)) == by_hand["baseline"]
    rollout = params.manip.rollout_at(profile)
    assert {k: list(v) if isinstance(v, tuple) else v for k, v in vars(rollout).items()} == by_hand["rollout"]
    assert params.active(params.manip.tiers) == (tuple(by_hand["tiers"][profile]) if profile in by_hand["tiers"]
                                                 else None)
    assert params.train.checkpoint == by_hand["checkpoint"]


def test_a_stage_refused_for_bad_params_prints_one_line(capsys):
    from trtm_bench.errors import BAD_INPUT_EXIT, run_script

    def main() -> None:
        raise ParamsError("params.yaml: gap.n_sim: expected an integer, got 'x'")

    with pytest.raises(SystemExit) as exit_:
        run_script(main)
    assert exit_.value.code == BAD_INPUT_EXIT
    assert capsys.readouterr().err == "error: params.yaml: gap.n_sim: expected an integer, got 'x'\n"
