import numpy as np
import pytest

from odin_id.params import MODEL_PARAM_NAMES, THRUSTER_NAMES, load_params, params_from_dict, save_params


def test_table2_values(table2):
    # paper Table 2 (docs/model.md)
    assert table2.m_kg == 126.55 and table2.rho_g_V_N == 1241.2 and table2.g_mps2 == 9.80
    assert table2.cb_m == (0.0009, 0.0002, -0.007)
    assert table2.drag_lin == (-27.03,) * 3 and table2.drag_cubic == (-897.66,) * 3
    assert table2.rot_drag_lin == (-13.79, -13.79, -11.94)
    assert table2.rot_drag_cubic == (-6.46, -6.46, -6.94)
    # positively buoyant by about 0.1 kg with g = 9.80
    assert table2.net_weight_N == pytest.approx(-1.01, abs=0.01)
    assert tuple(t.name for t in table2.thrusters) == THRUSTER_NAMES


def test_round_trip_is_exact(table2, tmp_path):
    p = table2.replace(drag_lin=(-27.030000000000001, -1 / 3, -np.pi), name="x")
    save_params(p, tmp_path / "p.toml")
    q = load_params(tmp_path / "p.toml")
    assert q == p
    assert q.sha256 == p.sha256
    np.testing.assert_array_equal(q.to_vector(), p.to_vector())


def test_sha256_identifies_physical_content(table2):
    assert table2.replace(name="other", description="d").sha256 == table2.sha256
    assert table2.replace(cb_m=(0.0009, 0.0002, -0.0071)).sha256 != table2.sha256
    assert len(table2.sha256) == 64


def test_vector_view_round_trips(table2):
    v = table2.to_vector()
    assert v.shape == (len(MODEL_PARAM_NAMES),) == (27,)
    assert MODEL_PARAM_NAMES[15:18] == ("drag_lin_1", "drag_lin_2", "drag_lin_3")
    assert table2.with_vector(v) == table2
    v2 = v.copy()
    v2[MODEL_PARAM_NAMES.index("zB")] = -0.01
    assert table2.with_vector(v2).cb_m[2] == -0.01


def _dict(table2):
    return table2.to_dict()


def test_missing_key_is_named(table2):
    d = _dict(table2)
    del d["rot_drag_cubic"]
    with pytest.raises(ValueError, match="missing key `rot_drag_cubic`"):
        params_from_dict(d, "bad.toml")


def test_wrong_shape_is_named(table2):
    d = _dict(table2)
    d["cb_m"] = [0.0, 0.0]
    with pytest.raises(ValueError, match=r"bad.toml: key `cb_m` must be an array of shape \(3,\)"):
        params_from_dict(d, "bad.toml")


def test_positive_drag_is_refused(table2, tmp_path):
    text = open(table2.source_path).read()
    f = tmp_path / "p.toml"
    f.write_text(text.replace("drag_lin = [-27.03, -27.03, -27.03]", "drag_lin = [27.03, -27.03, -27.03]"))
    with pytest.raises(ValueError, match="key `drag_lin`.*physically wrong sign"):
        load_params(f)
    with pytest.raises(ValueError, match="`m_kg`.*wrong sign"):
        table2.replace(m_kg=-1.0)


def test_thruster_map_must_be_monotonic(table2):
    d = _dict(table2)
    d["thrusters"]["h3"]["newtons"] = [-7.5, -4.6, -5.0, 0.0, 0.0, 2.3, 5.8, 9.5]
    with pytest.raises(ValueError, match="thrusters.h3.newtons` must be non-decreasing"):
        params_from_dict(d)
    d = _dict(table2)
    del d["thrusters"]["v4"]
    with pytest.raises(ValueError, match="thrusters.v4"):
        params_from_dict(d)


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        load_params(tmp_path / "nope.toml")
    (tmp_path / "b.toml").write_text("m_kg = [")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_params(tmp_path / "b.toml")


def test_read_toml_names_the_file(tmp_path):
    from odin_id.fileio import read_toml

    (tmp_path / "a.toml").write_text("x = 1\n")
    assert read_toml(tmp_path / "a.toml", "the file") == {"x": 1}
    with pytest.raises(ValueError, match=r"^the file not found; see docs$"):
        read_toml(tmp_path / "nope.toml", "the file", "; see docs")
    (tmp_path / "b.toml").write_text("x = [")
    with pytest.raises(ValueError, match=r"^the file is not valid TOML: "):
        read_toml(tmp_path / "b.toml", "the file")


def test_packaged_examples_are_found_from_any_folder(tmp_path, monkeypatch):
    from odin_id.data import example, examples
    from odin_id.planning.plan import read_plan

    monkeypatch.chdir(tmp_path)  # outside the repository: relative paths to data/ would fail here
    assert {"plans/surge_6m.json", "plans/stpp2_641.json", "params/table2.toml"} <= set(examples())
    path = example("plans/surge_6m.json")
    assert path.is_absolute() and path.is_file()
    assert read_plan(path).final_time_s == pytest.approx(42.55, abs=0.01)
    assert load_params(example("params/table2.toml")).sha256 == load_params().sha256
    with pytest.raises(
        ValueError, match=r"no packaged example 'plans/nope\.json'; available: .*plans/surge_6m\.json"
    ):
        example("plans/nope.json")
