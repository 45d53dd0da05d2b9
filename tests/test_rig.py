"""Rig files: both built-in rigs load; bad input fails before any simulation, naming the key."""

import tomllib
from importlib import resources

import numpy as np
import pytest

from pzh.network import build_network
from pzh.rig import RigError, builtin_rigs, load_rig


def _raw(name="nasser2000-double-ended"):
    return tomllib.loads(resources.files("pzh.rigs").joinpath(f"{name}.toml").read_text())


def _write(tmp_path, data):
    import json

    def dump(d, prefix=""):
        # small TOML writer sufficient for the rig schema (tables, arrays of tables, inline)
        lines = []
        scalars = {k: v for k, v in d.items() if not isinstance(v, (dict, list))
                   or (isinstance(v, list) and v and not isinstance(v[0], dict))}
        for k, v in scalars.items():
            lines.append(f"{k} = {json.dumps(v)}")
        for k, v in d.items():
            if isinstance(v, dict):
                lines.append(f"\n[{prefix}{k}]")
                lines.extend(dump(v, f"{prefix}{k}."))
            elif isinstance(v, list) and v and isinstance(v[0], dict):
                for item in v:
                    lines.append(f"\n[[{prefix}{k}]]")
                    lines.extend(dump(item, f"{prefix}{k}."))
        return lines

    f = tmp_path / "rig.toml"
    f.write_text("\n".join(dump(data)) + "\n")
    return f


def test_builtin_rigs_load_and_build():
    assert {"nasser2000-double-ended", "nasser2000-single-ended"} <= set(builtin_rigs())
    for name in builtin_rigs():
        rig = load_rig(name)
        net = build_network(rig)
        assert set(net.pistons) == {"pump", "cylinder.A", "cylinder.B"}
        assert set(net.valve_branches) == {"A", "B"}


def test_default_rig_matches_model_md(rig):
    net = build_network(rig)
    # SPB 4 lumps + SPA 4 lumps + CC3 2 lumps, the rest one lump per segment
    assert len([lp for lp in net.lumps if lp.component == "SPB"]) == 4
    assert net.path_volume("A") > 0 and net.path_volume("B") > 0
    assert rig.group_air_fraction("pipe_A") == pytest.approx(2 * rig.fluid.air_fraction)
    assert rig.stack.x_o == pytest.approx(110e-6 / 150)


def test_roundtrip_writer_reproduces_the_default(tmp_path, rig):
    assert load_rig(_write(tmp_path, _raw())) == rig


@pytest.mark.parametrize(
    "edit, key, hint",
    [
        (lambda d: d["fluid"].__setitem__("viscosity", "-1 Pa*s"), "fluid.viscosity", "> 0"),
        (lambda d: d["fluid"].__setitem__("air_fraction", 1.2), "fluid.air_fraction", "[0, 1)"),
        (lambda d: d["fluid"].__setitem__("air_fraction", -0.1), "fluid.air_fraction", "[0, 1)"),
        (lambda d: d["paths"][1]["components"][3]["segments"][0].__setitem__("air_fraction", 2),
         "paths['B'].components['SPB'].segments[0].air_fraction", "[0, 1)"),
        (lambda d: d["stack"].__setitem__("stiffness", "37 kg"), "stack.stiffness", "N/m"),
        (lambda d: d["stack"].__setitem__("stiffness", 37), "stack.stiffness", "no unit"),
        (lambda d: d["paths"][1]["components"][3]["segments"][0].__setitem__("D", "0 mm"),
         "paths['B'].components['SPB'].segments[0].D", "> 0"),
        (lambda d: d["paths"][1]["components"][3]["segments"][0].__setitem__("lumps", 0),
         "lumps", "greater than or equal to 1"),
        (lambda d: d["mechanics"].pop("rod_mass"), "mechanics.rod_mass", "Field required"),
        (lambda d: d["fluid"].__setitem__("viscosty", "1 Pa*s"), "fluid.viscosty",
         "did you mean 'viscosity'"),
    ],
)
def test_invalid_rig_names_key_and_allowed_range(tmp_path, edit, key, hint):
    data = _raw()
    edit(data)
    with pytest.raises(RigError) as exc:
        load_rig(_write(tmp_path, data))
    msg = str(exc.value)
    assert "rig.toml" in msg and key in msg and hint in msg, msg


def test_unknown_set_key_lists_the_settable_keys():
    with pytest.raises(RigError, match=r"--set fluid\.viscocity: unknown key.*fluid\.viscosity"):
        load_rig(overrides={"fluid.viscocity": "0.03 Pa*s"})


def test_set_overrides_apply_with_units():
    rig = load_rig(overrides={"fluid.viscosity": "30 mPa*s", "fluid.air_fraction": "0.01",
                              "valves.transition_time": "20 ms"})
    assert rig.fluid.viscosity == pytest.approx(0.03)
    assert rig.valves.transition_time == pytest.approx(0.02)
    # uniform air: pipe A's own value is cleared too
    assert all(rig.group_air_fraction(g) == 0.01 for g in rig.groups())


def test_set_rejects_out_of_range_air():
    with pytest.raises(RigError, match=r"fluid\.air_fraction: must be in \[0, 1\)"):
        load_rig(overrides={"fluid.air_fraction": "1.5"})


def test_group_with_two_air_fractions_is_refused(tmp_path):
    data = _raw()
    data["paths"][1]["components"][3]["group"] = "connectors"  # SPB into connectors
    data["paths"][1]["components"][3]["segments"][0]["air_fraction"] = 0.05
    with pytest.raises(RigError, match="group 'connectors'.*different air fractions"):
        load_rig(_write(tmp_path, data))


def test_missing_file_and_unknown_builtin():
    with pytest.raises(RigError, match="no such rig file"):
        load_rig("does-not-exist.toml")
    with pytest.raises(RigError, match="unknown rig 'nope'"):
        load_rig("nope")


def test_fitting_geometry_takes_loss_factor_from_fluids(tmp_path):
    from fluids.fittings import bend_rounded

    data = _raw()
    seg = data["paths"][1]["components"][3]["segments"][0]
    seg["ld"] = 0.0
    seg["fittings"] = [{"kind": "bend", "angle": 90.0, "radius": "10 mm"}]
    rig = load_rig(_write(tmp_path, data))
    s = rig.paths[1].components[3].segments[0]
    K = bend_rounded(Di=1.7526e-3, angle=90.0, rc=10e-3, Re=1800)
    assert s.total_ld(1800) == pytest.approx(K / (64 / 1800))


def test_parameter_names_without_a_model_are_the_models():
    """The parameter list a spec, a sweep and --param check names against is the model's
    own, in its order, with the rig's values (its defaults), for every built-in rig."""
    from pzh.model import build_model, parameter_defaults

    for name in builtin_rigs():
        rig = load_rig(name)
        m = build_model(rig)
        d = parameter_defaults(rig)
        assert list(d) == m.p_names, name
        assert np.allclose(list(d.values()), m.p_default), name


def _with_fitting(tmp_path, fitting, D="10 mm"):
    """The default rig with one fitting on the tee CC1 (a 10 mm segment of the pump path)."""
    data = _raw()
    comp = next(c for c in data["paths"][0]["components"] if c["name"] == "CC1")
    comp["segments"][0].update(D=D, K=0.0, fittings=[fitting])
    return _write(tmp_path, data)


def test_contraction_and_expansion_loss_factors_refer_to_the_segment(tmp_path):
    """A contraction's K (fluids: at the narrower pipe's velocity) is scaled by (D/D2)^4 to
    the segment's; an expansion's is at the segment's velocity already."""
    from fluids.fittings import contraction_sharp, diffuser_sharp

    f = 64 / 1800
    rig = load_rig(_with_fitting(tmp_path, {"kind": "contraction", "D2": "5 mm"}))
    seg = rig.paths[0].components[1].segments[0]
    assert seg.total_ld(1800) == pytest.approx(contraction_sharp(10e-3, 5e-3) * 16 / f)
    rig = load_rig(_with_fitting(tmp_path, {"kind": "expansion", "D2": "12 mm"}))
    seg = rig.paths[0].components[1].segments[0]
    assert seg.total_ld(1800) == pytest.approx(diffuser_sharp(10e-3, 12e-3) / f)


@pytest.mark.parametrize("fitting, says", [
    ({"kind": "contraction", "D2": "12 mm"}, 'larger than the segment\'s D = 10 mm; use kind = '
                                             '"expansion"'),
    ({"kind": "expansion", "D2": "5 mm"}, 'smaller than the segment\'s D = 10 mm; use kind = '
                                          '"contraction"'),
    ({"kind": "contraction", "D2": "10 mm"}, "no change of section and no loss; remove"),
    ({"kind": "expansion", "D2": "0.01 m"}, "no change of section and no loss; remove"),
    ({"kind": "bend", "angle": 90.0}, "a bend needs radius"),
    ({"kind": "bend", "angle": 90.0, "radius": "5 mm", "D2": "5 mm"}, "remove D2"),
    ({"kind": "expansion"}, "an expansion needs D2"),
    ({"kind": "contraction", "D2": "5 mm", "angle": 30.0}, "remove angle"),
])
def test_a_fitting_at_odds_with_its_kind_is_refused(tmp_path, fitting, says):
    """A contraction to a larger diameter, an expansion to a smaller one, either to the same
    diameter, or a fitting missing (or given) keys its kind does (not) use, is refused when
    the rig loads, naming the segment and the fitting."""
    with pytest.raises(RigError) as exc:
        load_rig(_with_fitting(tmp_path, fitting))
    msg = str(exc.value)
    assert "rig.toml" in msg and "paths['pump'].components['CC1'].segments[0]" in msg, msg
    assert "fittings[0]" in msg and says in msg, msg
