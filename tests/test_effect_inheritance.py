"""Effect parameters inherited from another effect follow it through overrides.

``motility_mcfl1.Ahat`` and ``mcfl2.tau_A``/``tau_P`` default to MCFL-I's values. A scene
re-read with an override of MCFL-I's value (``Scene.with_overrides``, every sweep point)
must use the new value, not keep the one inherited when the scene was first read.
"""

from pathlib import Path

import pytest

from epimodel.scene import Scene
from epitool.errors import InputError

SCENES = Path(__file__).resolve().parents[1] / "sample_data" / "scenes"


def test_inherited_values_follow_an_override_of_their_source():
    sc = Scene.from_toml(SCENES / "fig1_b_mcfl12.toml")
    assert sc.effects["motility_mcfl1"].Ahat == sc.effects["mcfl1"].Ahat == 1.5
    s2 = sc.with_overrides("effects.mcfl1.Ahat=0.9", "effects.mcfl1.tau_A=60")
    assert s2.effects["mcfl1"].Ahat == 0.9 and s2.effects["motility_mcfl1"].Ahat == 0.9
    assert s2.effects["mcfl2"].tau_A == 60.0 and s2.effects["mcfl2"].tau_P == 120.0
    # the scene file leaves the inherited keys out; read back, the same kernel parameters
    d = sc.to_dict()["effects"]
    assert "Ahat" not in d["motility_mcfl1"] and "tau_A" not in d["mcfl2"]
    back = Scene.from_dict(sc.to_dict(), sc.source)
    assert all(back.effects[n].params() == sc.effects[n].params() for n in sc.effects)
    assert back.to_toml() == sc.to_toml()


def test_an_explicit_value_that_contradicts_its_source_is_still_refused():
    sc = Scene.from_toml(SCENES / "fig1_b_mcfl1.toml")
    with pytest.raises(InputError, match=r"motility_mcfl1.Ahat = 0.7 differs from mcfl1.Ahat = 1.5"):
        sc.with_overrides("effects.motility_mcfl1.Ahat=0.7")
    # given explicitly and equal, it is kept in the scene file
    s2 = sc.with_overrides("effects.motility_mcfl1.Ahat=1.5")
    assert s2.to_dict()["effects"]["motility_mcfl1"]["Ahat"] == 1.5
