"""Typed config schema: unknown keys, wrong types, overrides, nested sections, cross-field checks."""

import pytest

from localize.schema import ConfigError, apply_overrides, from_dict, load_config, safe_load
from localize.swapf.config import LocalizeConfig


def test_defaults_and_overrides(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("filter:\n  n_particles: 1234\nsensor:\n  sigma_m: 4.5\n")
    cfg = load_config(LocalizeConfig, p, ["filter.resampler=residual", "mapping.water=ground"])
    assert cfg.filter.n_particles == 1234 and cfg.sensor.sigma_m == 4.5
    assert cfg.filter.resampler == "residual" and cfg.mapping["water"] == "ground"
    assert cfg.motion.alt_min == 100.0  # untouched default


@pytest.mark.parametrize(
    "data,match",
    [
        ({"filtre": {}}, r"unknown key\(s\) \['filtre'\]"),
        ({"filter": {"n_particle": 3}}, r"filter: unknown key\(s\) \['n_particle'\]"),
        ({"filter": {"n_particles": "many"}}, r"filter.n_particles: got 'many', expected int"),
        ({"filter": {"resampler": "best"}}, r"filter.resampler: got 'best', expected one of"),
        ({"filter": {"recovery": True, "alpha_slow": 0.2, "alpha_fast": 0.1}}, r"alpha_slow < alpha_fast"),
        ({"motion": {"alt_min": 500, "alt_max": 200}}, r"empty altitude range"),
        ({"sensor": {"likelihood": "magic"}}, r"sensor.likelihood: got 'magic'"),
        ({"init": {"ring_edges_m": [0, 30, 20]}}, r"init.ring_edges_m.*increasing"),
        ({"sensor": {"sigma_m": 10, "sigma_max_m": 5}}, r"sigma_max_m.*>= sigma_m"),
        ({"sensor": {"sigma_m": float("nan")}}, r"sensor.sigma_m: got NaN, expected a number"),
        ({"sensor": {"sigma_m": float("inf")}}, r"sensor.sigma_m: got inf, expected a finite number"),
        ({"motion": {"alt_min": float("-inf")}}, r"motion.alt_min: got -inf, expected a finite number"),
    ],
)
def test_errors_name_file_and_key(tmp_path, data, match):
    import yaml

    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=match) as e:
        load_config(LocalizeConfig, p)
    assert "bad.yaml" in str(e.value)


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match=r"nope\.yaml.*config file not found|config file not found.*nope\.yaml"):
        load_config(LocalizeConfig, tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match=r"config file is a folder, expected a YAML file"):
        load_config(LocalizeConfig, tmp_path)
    (tmp_path / "b.yaml").write_text("filter: [1, 2\n")
    with pytest.raises(ConfigError, match=r"b\.yaml.*not valid YAML") as e:
        load_config(LocalizeConfig, tmp_path / "b.yaml")
    assert "\n" not in str(e.value) and "line 2" in str(e.value)  # one line, saying where
    with pytest.raises(ConfigError, match="expected key.path=value"):
        apply_overrides({}, ["filter.n_particles"])
    # a section written twice: PyYAML would keep the second and drop the first's settings silently
    (tmp_path / "dup.yaml").write_text("filter:\n  n_particles: 100\nsensor: {}\nfilter:\n  ess_threshold: 0.6\n")
    with pytest.raises(ConfigError, match=r"dup\.yaml: not valid YAML \(duplicate key 'filter' \(first at line 1.*at line 4"):
        load_config(LocalizeConfig, tmp_path / "dup.yaml")
    assert safe_load("base: &b {x: 1, z: 3}\nd:\n  <<: *b\n  x: 2\n")["d"] == {"x": 2, "z": 3}  # merges may override
    (tmp_path / "bin.yaml").write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    with pytest.raises(ConfigError, match=r"bin.yaml: not a UTF-8 text file.*expected a YAML config"):
        load_config(LocalizeConfig, tmp_path / "bin.yaml")


def test_unknown_top_level_key_and_override_into_a_value(tmp_path):
    import yaml

    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump({"filter": {"n_particles": 100}, "fliter": 1}))
    with pytest.raises(ConfigError, match=r"^\S*c.yaml: unknown key\(s\) \['fliter'\]") as e:
        load_config(LocalizeConfig, p)
    assert ": :" not in str(e.value)
    p.write_text(yaml.safe_dump({"filter": {"n_particles": 100}}))
    with pytest.raises(ConfigError, match=r"'filter.n_particles' is a single value \(100\), not a section"):
        load_config(LocalizeConfig, p, ["filter.n_particles.x=3"])


def test_ints_accepted_as_floats_but_not_bools():
    cfg = from_dict(LocalizeConfig, {"sensor": {"sigma_m": 5}})
    assert isinstance(cfg.sensor.sigma_m, float)
    with pytest.raises(ConfigError, match="expected float"):
        from_dict(LocalizeConfig, {"sensor": {"sigma_m": True}})


def test_floats_in_exponent_notation_are_numbers(tmp_path):
    """YAML 1.2 floats: ``1e-3`` (PyYAML's YAML 1.1 reads it as a string) in files and overrides."""
    from localize.schema import safe_load

    p = tmp_path / "c.yaml"
    p.write_text("sensor:\n  sigma_m: 6e0\n  sigma_max_m: 3E1\nfilter:\n  alpha_slow: 1e-3\n")
    cfg = load_config(LocalizeConfig, p, ["filter.alpha_fast=2.5e-1"])
    assert (cfg.sensor.sigma_m, cfg.sensor.sigma_max_m, cfg.filter.alpha_slow, cfg.filter.alpha_fast) == (6.0, 30.0, 1e-3, 0.25)
    assert safe_load("a: 10\nb: 1.5\nc: .5\nd: '1e-3'\ne: 1e3x") == {"a": 10, "b": 1.5, "c": 0.5, "d": "1e-3", "e": "1e3x"}


def test_safe_load_stays_safe():
    import yaml

    from localize.schema import safe_load

    with pytest.raises(yaml.YAMLError):
        safe_load("a: !!python/object/apply:os.system ['true']")


def test_an_override_that_is_not_yaml_is_a_config_error():
    with pytest.raises(ConfigError, match=r"override 'filter.n_particles=\[1': the value '\[1' is not valid YAML"):
        load_config(LocalizeConfig, None, ["filter.n_particles=[1"])


def test_partial_section_keeps_parent_defaults():
    """LocalizeConfig's filter defaults differ from FilterConfig's: a partial section keeps them."""
    full = LocalizeConfig()
    cfg = from_dict(LocalizeConfig, {"filter": {"n_particles": 10}})
    assert cfg.filter.n_particles == 10
    assert cfg.filter.tempering_ess == full.filter.tempering_ess != 0.0


def test_list_item_overrides():
    data = {"stages": [{"epochs": 1}, {"epochs": 2}]}
    assert apply_overrides(data, ["stages.1.epochs=5"])["stages"][1]["epochs"] == 5
    with pytest.raises(ConfigError, match=r"'stages' is not a list in the config file"):
        apply_overrides({}, ["stages.0.epochs=5"])
    with pytest.raises(ConfigError, match=r"not an item index"):
        apply_overrides(data, ["stages.7.epochs=5"])
    ints = {"size": [256, 256]}  # a path through a list item that is a number: an error, not a TypeError
    with pytest.raises(ConfigError, match=r"'size.0' is a single value \(256\), not a section"):
        apply_overrides(ints, ["size.0.x=1"])


def test_a_list_given_as_text_says_how_a_list_is_written():
    """segment.size=256x256 (the CLI's --size spelling) in a config: the error shows the list syntax."""
    from pipelines.config import SegmentConfig

    with pytest.raises(ConfigError, match=r"size: got '256x256', expected a list of int or null \(a list is written \[a, b\]\)"):
        from_dict(SegmentConfig, {"checkpoint": "c", "size": "256x256"})
    with pytest.raises(ConfigError, match=r"batch: got 'four', expected int$"):  # no such hint where no list is meant
        from_dict(SegmentConfig, {"checkpoint": "c", "batch": "four"})


def test_an_override_value_with_a_hash_is_taken_as_written():
    """YAML would cut 'my flight #1/video.mp4' at the '#' (a comment): a command line has none."""
    assert apply_overrides({}, ["inputs.video=/data/my flight #1/video.mp4"])["inputs"]["video"] == "/data/my flight #1/video.mp4"
    assert apply_overrides({}, ["name=run#3"])["name"] == "run#3"  # no space before it: YAML keeps it too
    assert apply_overrides({}, ["n=3"])["n"] == 3
    assert apply_overrides({}, ["name='a #1'"])["name"] == "a #1"  # quoted: YAML's own reading



def test_importing_localize_sets_passive_openmp_waiting_unless_the_user_chose():
    """numba's OpenMP workers spin after each loop by default, slowing the numpy that follows on 2 cores:
    ``import localize`` asks for passive waiting, but a value the user set stands."""
    import os
    import subprocess
    import sys

    code = "import os, localize; print(os.environ['OMP_WAIT_POLICY'])"
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert out.stdout.strip() == "PASSIVE", out.stderr
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         env=dict(env, OMP_WAIT_POLICY="ACTIVE"))
    assert out.stdout.strip() == "ACTIVE", out.stderr


def test_yaml_1_2_integers_and_booleans():
    """PyYAML's YAML 1.1 rules read a leading zero as octal (camera.yaml 'width: 0640' was 416), '1:30' as
    base 60, a date as a date, and yes / no / on / off as booleans (a class named 'no' became False)."""
    got = safe_load("w: 0640\na: 010\nb: 1:30\nc: 2024-01-01\nd: no\ne: yes\nf: on\ng: true\nh: False\n"
                    "i: 0x1F\nj: 0o17\nk: -5\nl: +3\nm: 1_000\n")
    assert got == {"w": 640, "a": 10, "b": "1:30", "c": "2024-01-01", "d": "no", "e": "yes", "f": "on", "g": True,
                   "h": False, "i": 31, "j": 15, "k": -5, "l": 3, "m": "1_000"}
    with pytest.raises(ConfigError, match="expected float"):
        from_dict(LocalizeConfig, {"sensor": {"sigma_m": "1:30"}})  # a string now, refused by the schema
    cfg = load_config(LocalizeConfig, None, ["mapping.vehicle=no"])  # a class name, not a boolean
    assert cfg.mapping["vehicle"] == "no"


def test_a_huge_integer_and_keys_of_mixed_types_are_config_errors():
    with pytest.raises(ConfigError, match="too large"):
        from_dict(LocalizeConfig, {"sensor": {"sigma_m": 10 ** 400}})
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \[1, 'bogus'\]"):
        from_dict(LocalizeConfig, {1: 2, "bogus": 3})


def test_a_yaml_alias_bomb_is_refused_before_it_expands(tmp_path, monkeypatch):
    """Nine levels of nested anchors (under 500 bytes) stand for 10^9 values: a config check's error message
    (the value's repr) ran out of memory. Documents that expand beyond MAX_YAML_NODES are refused, and
    error messages show values cut short."""
    import yaml

    import localize.schema
    from localize.formats import FormatError, read_camera
    from localize.schema import MAX_YAML_NODES, safe_load, short_repr

    built = [0]  # values constructed: none of the bomb's (refused before construction)
    real = localize.schema._SafeLoader.construct_object
    monkeypatch.setattr(localize.schema._SafeLoader, "construct_object",
                        lambda self, node, deep=False: (built.__setitem__(0, built[0] + 1), real(self, node, deep))[1])

    lines = ['l0: &l0 ["x","x","x","x","x","x","x","x","x","x"]']
    for i in range(1, 9):
        lines.append(f"l{i}: &l{i} [" + ",".join([f"*l{i - 1}"] * 10) + "]")
    text = "\n".join(lines) + "\nname: *l8\n"
    assert len(text) < 800
    with pytest.raises(yaml.YAMLError, match=r"aliases \(anchors\) expand it to .* expected at most"):
        safe_load(text)
    (tmp_path / "camera.yaml").write_text(text)
    with pytest.raises(FormatError, match="camera.yaml"):
        read_camera(tmp_path / "camera.yaml")
    assert built[0] == 0
    assert safe_load("a: &x [1, 2]\nb: *x\n") == {"a": [1, 2], "b": [1, 2]}  # ordinary anchors still load
    assert built[0] > 0  # (the count sees construction)
    with pytest.raises(yaml.YAMLError, match="recursive alias"):
        safe_load("a: &x [1, *x]\n")
    assert len(short_repr([[list(range(100))] * 100] * 100)) < 400
    assert MAX_YAML_NODES >= 100_000
