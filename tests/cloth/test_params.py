from __future__ import annotations

import pytest

from trtm_bench.cloth.params import ClothParams, StepParams


def test_defaults_are_valid_and_round_trip(tmp_path):
    p = ClothParams()
    path = tmp_path / "cloth.yaml"
    path.write_text("cloth:\n" + "".join(f"  {k}: {v}\n" for k, v in p.to_dict().items()))
    assert ClothParams.load(path) == p


def test_bad_values_name_the_field(tmp_path):
    with pytest.raises(ValueError, match="thickness"):
        ClothParams(thickness=-1)
    with pytest.raises(ValueError, match="friction"):
        ClothParams(friction=float("nan"))
    with pytest.raises(ValueError, match="substeps"):
        StepParams(substeps=0)
    path = tmp_path / "bad.yaml"
    path.write_text("stiffness: 3\n")
    with pytest.raises(ValueError, match=r"bad\.yaml.*unknown cloth parameter.*stiffness"):
        ClothParams.load(path)


def test_named_cloth_models_and_the_generation_model():
    from trtm_bench.cloth.params import CLOTH_MODELS, cloth_model
    from trtm_bench.errors import InputError
    from trtm_bench.gap.extend import generation_model

    assert cloth_model("symmetric") == ClothParams()
    assert generation_model(cloth_model="blender_fit")["params"] == CLOTH_MODELS["blender_fit"]
    assert CLOTH_MODELS["blender_fit"].rest_scale < 1
    # the default: blender_fit with its edges' crease, the model before still selectable by name
    from trtm_bench.cloth.params import DEFAULT_CLOTH_MODEL

    assert DEFAULT_CLOTH_MODEL == "blender_crease"
    assert CLOTH_MODELS["blender_crease"] == CLOTH_MODELS["blender_fit"].replace(crease=CLOTH_MODELS["blender_crease"].crease)
    assert CLOTH_MODELS["blender_crease"].crease > 0 and CLOTH_MODELS["blender_fit"].crease == 0
    with pytest.raises(InputError, match="cloth model 'nylon'"):
        cloth_model("nylon")
    with pytest.raises(InputError, match="give one"):
        generation_model(cloth_params="a.yaml", cloth_model="blender_fit")


@pytest.mark.parametrize("value", [float("inf"), float("-inf"), float("nan")])
def test_cloth_params_must_be_finite(value):
    with pytest.raises(ValueError, match="finite"):
        ClothParams(friction=value)
