"""The `manip` section of params.yaml as the `querying` and `trials` stages read it."""

from __future__ import annotations


def stage_params(path: str) -> dict:
    """The `manip` section of params.yaml plus `base.profile` and `base.seed`, `train.checkpoint` as `checkpoint`,
    the profile's counts and baselines, and `rollout` with the profile's `rollout_profiles` overrides; errors
    name the field."""
    import yaml

    with open(path) as fh:
        params = yaml.safe_load(fh)
    try:
        base, manip = params["base"], params["manip"]
        manip = dict(manip, profile=base["profile"], seed=int(base["seed"]),
                     checkpoint=(params.get("train") or {}).get("checkpoint"))
        manip["count"] = int(manip["counts"][base["profile"]])
        manip["baseline"] = dict(manip["baselines"][base["profile"]])
        # the rollout extension's settings, with the profile's overrides (`manip.rollout_profiles`)
        overrides = (manip.get("rollout_profiles") or {}).get(base["profile"]) or {}
        manip["rollout"] = dict(manip.get("rollout") or {}, **overrides)
    except (KeyError, TypeError) as exc:
        raise SystemExit(f"{path}: missing field {exc} (expected base.profile, base.seed, manip.counts.<profile>, "
                         "manip.baselines.<profile>)")
    return manip
