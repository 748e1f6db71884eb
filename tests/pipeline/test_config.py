"""Config loading: defaults, extends, overrides, and a clear error for every bad input."""
import math
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.config import ConfigError, PipelineConfig, build_config, load_config

REPO_CONFIGS = __import__("pathlib").Path(__file__).resolve().parents[2] / "configs"


def write(tmp_path, text, name="c.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


class TestLoad:
    def test_paper_config_holds_the_paper_values(self):
        cfg = load_config(REPO_CONFIGS / "paper.yaml")
        assert cfg.name == "paper"
        assert cfg.scene.particles == 4000 and cfg.scene.density == 2.0e3
        assert cfg.contact.kn == 2.5e8 and cfg.contact.kt_over_kn == 0.25 and cfg.contact.friction == 0.5
        assert cfg.integration.dt == 1e-6 and cfg.scene.uniformity_coefficient == 1.69
        assert 0 < cfg.dt_ratio <= cfg.integration.max_dt_fraction

    def test_paper_config_lists_every_field(self):
        # dvc.yaml tracks each field of configs/paper.yaml as a param: none may be left to a default, which DVC
        # would not see change
        import yaml
        data = yaml.safe_load((REPO_CONFIGS / "paper.yaml").read_text())
        assert set(data) == set(PipelineConfig.model_fields) - {"name"}
        for sec in data:
            assert set(data[sec] or {}) == set(PipelineConfig.model_fields[sec].annotation.model_fields), sec

    def test_the_defaults_are_the_paper_run(self, tmp_path):
        """A config that names no field (or leaves one out) gets configs/paper.yaml's value, not another."""
        paper = load_config(REPO_CONFIGS / "paper.yaml")
        bare = load_config(write(tmp_path, "{}\n", "paper.yaml"))
        assert bare == paper

    def test_smoke_extends_paper_and_takes_its_own_name(self):
        cfg = load_config(REPO_CONFIGS / "smoke.yaml")
        assert cfg.name == "smoke" and cfg.scene.particles == 300 and cfg.contact.kn == 2.5e8

    def test_study_config_is_a_few_lines(self, tmp_path):
        base = write(tmp_path, "scene:\n  particles: 500\n", "base.yaml")
        p = write(tmp_path, f"extends: {base.name}\ncontact:\n  friction: 0.3\n", "study.yaml")
        cfg = load_config(p)
        assert (cfg.name, cfg.scene.particles, cfg.contact.friction) == ("study", 500, 0.3)

    def test_set_override(self):
        cfg = load_config(REPO_CONFIGS / "smoke.yaml", ["scene.seed=7", "contact.friction=0.25"])
        assert cfg.scene.seed == 7 and cfg.contact.friction == 0.25

    def test_a_mapping_set_merges_into_its_section(self):
        """--set 'contact={friction: 0.3}' sets that field only: the section's others keep the config's values."""
        base = load_config(REPO_CONFIGS / "smoke.yaml")  # its scene and biaxial differ from the defaults
        cfg = load_config(REPO_CONFIGS / "smoke.yaml", ["scene={seed: 7}", "biaxial={record_every_strain: 2e-3}"])
        assert cfg.scene == base.scene.model_copy(update={"seed": 7}) and cfg.scene.particles == 300
        assert cfg.biaxial == base.biaxial.model_copy(update={"record_every_strain": 2e-3})

    @pytest.mark.parametrize("text, needle", [
        ("contact={friction: 0.3, friction: 0.4}", "duplicate key 'friction'"),
        ("contact={}", "an empty mapping sets nothing"),
    ])
    def test_a_mapping_set_refuses_what_it_cannot_mean(self, text, needle):
        with pytest.raises(ConfigError, match=needle):
            load_config(REPO_CONFIGS / "smoke.yaml", [text])

    def test_a_field_set_twice_through_a_mapping_is_refused(self):
        with pytest.raises(ConfigError, match=r"--set contact.friction is given twice \('contact.friction=0.3' and "):
            load_config(REPO_CONFIGS / "smoke.yaml", ["contact.friction=0.3", "contact={friction: 0.4}"])

    def test_an_integer_may_be_written_with_an_exponent(self):
        assert load_config(REPO_CONFIGS / "smoke.yaml", ["scene.particles=1e3"]).scene.particles == 1000
        assert load_config(REPO_CONFIGS / "smoke.yaml", ["scene.seed=1e18"]).scene.seed == 10 ** 18  # exact
        assert load_config(REPO_CONFIGS / "smoke.yaml", ["scene.seed=12345678901234567e2"]).scene.seed == \
            1234567890123456700
        with pytest.raises(ConfigError, match="scene.particles"):
            load_config(REPO_CONFIGS / "smoke.yaml", ["scene.particles=1.0005e3"])  # 1000.5


BAD = [
    ("scene:\n  particls: 10\n", "scene.particls: unknown field"),
    ("scence:\n  particles: 10\n", "scence: unknown field"),
    ("scene:\n  particles: many\n", "scene.particles"),
    ("scene:\n  d50: -1.0e-3\n", "scene.d50"),
    ("scene:\n  particles: 3\n", "scene.particles"),
    ("scene:\n  uniformity_coefficient: 2.9\n", "choose"),
    ("scene:\n  d_min_ratio: 0.6\n", "d_min_ratio + d_max_ratio"),
    ("contact:\n  kn: 0\n", "contact.kn"),
    ("contact:\n  friction: -0.1\n", "contact.friction"),
    ("scene:\n  density: .nan\n", "scene.density"),
    ("integration:\n  dt: .inf\n", "integration.dt"),
    ("integration:\n  dt: 1.0e-4\n", "critical estimate"),
    ("biaxial:\n  final_axial_strain: 1.0\n", "biaxial.final_axial_strain"),
    ("slip:\n  strains: [0.01]\n", "slip.strains"),
    ("- a\n- b\n", "top level must be a mapping"),
    ("scene: [unclosed\n", "YAML syntax error"),
    ("scene:\n  seed: 2\nscene:\n  particles: 500\n", "duplicate key 'scene' \\(first on line 1\\)"),
    ("scene:\n  seed: 2\n  seed: 3\n", "duplicate key 'seed' \\(first on line 2\\)"),
    ("extends: nowhere.yaml\n", "extends a missing file"),
    ("slip:\n  strains: [0.1, 0.2, 0.3]\n", "ask for eps22 = 0.3, at or past biaxial.final_axial_strain = 0.25"),
    ("consolidation:\n  confining_stress: 3\n", "consolidation.confining_stress = 3 Pa is below packing.pressure"),
    # YAML 1.1 reads these as booleans, which pydantic would take as 1 and 0
    ("contact:\n  friction: yes\n", "contact.friction: must be a number, not a boolean"),
    ("scene:\n  seed: true\n", "scene.seed: must be a number, not a boolean"),
    ("slip:\n  strains: [0.01, on, 0.1]\n", "slip.strains: must be a number, not a boolean"),
    ("biaxial:\n  snapshot_increment: 0.02\n  snapshot_every_strain: 0.01\n",
     "biaxial: snapshot_increment \\(0.02\\) must be smaller than snapshot_every_strain \\(0.01\\)"),
]


class TestBadInput:
    @pytest.mark.parametrize("text,needle", BAD)
    def test_error_names_the_field(self, tmp_path, text, needle):
        with pytest.raises(ConfigError, match=needle.replace("+", r"\+").replace("[", r"\[")):
            load_config(write(tmp_path, text))

    def test_merge_keys_and_anchors_still_work(self, tmp_path):
        """`<<: *anchor` repeats keys on purpose: not a duplicate."""
        cfg = load_config(write(tmp_path, "packing: &budget {max_steps: 500}\n"
                                          "consolidation:\n  <<: *budget\n  check_every: 100\n"))
        assert cfg.packing.max_steps == cfg.consolidation.max_steps == 500
        assert cfg.consolidation.check_every == 100

    def test_an_unhashable_key_is_a_config_error(self, tmp_path):
        with pytest.raises(ConfigError, match="YAML syntax error"):
            load_config(write(tmp_path, "? [1, 2]\n: 3\n"))

    def test_numpy_booleans_and_tuples_are_refused_too(self):
        import numpy as np
        with pytest.raises(ConfigError, match="contact.friction: must be a number, not a boolean"):
            build_config({"name": "t", "contact": {"friction": np.True_}})
        with pytest.raises(ConfigError, match="slip.strains: must be a number, not a boolean"):
            build_config({"name": "t", "slip": {"strains": (0.01, True, 0.1)}})

    def test_missing_file(self, tmp_path):
        with pytest.raises(ConfigError, match="not found"):
            load_config(tmp_path / "absent.yaml")
        with pytest.raises(ConfigError, match="is a folder, not a file"):
            load_config(tmp_path)

    @pytest.mark.parametrize("text", ["scene.seed", "=3", "scene..seed=3"])
    def test_bad_override(self, text):
        with pytest.raises(ConfigError, match="expected section.field=value, e.g. --set scene.seed=2"):
            load_config(REPO_CONFIGS / "smoke.yaml", [text])

    def test_unstable_dt_allowed_explicitly(self, tmp_path):
        p = write(tmp_path, "integration:\n  dt: 1.0e-5\n  allow_unstable_dt: true\n")
        assert load_config(p).dt_ratio > 1

    def test_cross_check_messages_read_without_pydantics_prefix(self, tmp_path):
        with pytest.raises(ConfigError) as ei:
            load_config(write(tmp_path, "consolidation:\n  confining_stress: 3\n"))
        assert "\n  consolidation.confining_stress = 3 Pa" in str(ei.value)
        assert "Value error" not in str(ei.value) and "top level" not in str(ei.value)


class TestServoLoopGain:
    """The stress servos' estimated loop gains (pipeline.dem.servo_loop_gain_estimate): above 1 the config is refused,
    naming each stage's servo gain and a value that passes."""

    def test_the_paper_servos_are_far_from_ringing(self):
        gains = load_config(REPO_CONFIGS / "paper.yaml").servo_loop_gains
        assert set(gains) == {"packing", "consolidation", "biaxial"}
        assert all(0 < g < 0.25 for g in gains.values())

    def test_large_discs_are_refused_with_the_gains_that_pass(self):
        """The gain grows as d50 (the dashpots go with sqrt(mass)): at 12.5 x the paper's d50 the packing and biaxial
        servos pass 1, the consolidation's (gain 0.02) does not."""
        with pytest.raises(ConfigError) as ei:
            load_config(REPO_CONFIGS / "smoke.yaml", ["scene.d50=0.05"])
        msg = str(ei.value)
        assert "packing.servo_gain = 0.05 gives 1.2" in msg and "biaxial.servo_gain = 0.1 gives 1.8" in msg
        assert "consolidation.servo_gain" not in msg and "allow_unstable_servo" in msg
        fixes = [f"{k}.servo_gain={v}" for k, v in re.findall(r"(\w+)\.servo_gain = [\d.]+ gives [\d.]+: lower it "
                                                              r"to ([\d.e-]*\d) or less", msg)]
        assert len(fixes) == 2
        gains = load_config(REPO_CONFIGS / "smoke.yaml", ["scene.d50=0.05"] + fixes).servo_loop_gains  # typed back
        assert 0.95 < max(gains.values()) <= 1.0

    def test_a_ringing_servo_is_allowed_explicitly(self):
        cfg = load_config(REPO_CONFIGS / "smoke.yaml", ["scene.d50=0.05", "integration.allow_unstable_servo=true"])
        assert cfg.servo_loop_gains["biaxial"] > 1

    def test_a_smaller_time_step_raises_the_gain(self):
        """The dashpots' part of G goes as 1 / dt (the servo's rate is gain (sigma - target) / (kn / thickness) / dt;
        the springs' part does not): a tenth of the paper's dt makes the biaxial servo ring."""
        base = load_config(REPO_CONFIGS / "paper.yaml").servo_loop_gains["biaxial"]
        with pytest.raises(ConfigError, match="biaxial.servo_gain = 0.1 gives"):
            load_config(REPO_CONFIGS / "paper.yaml", ["integration.dt=1e-7"])
        small = load_config(REPO_CONFIGS / "paper.yaml",
                            ["integration.dt=1e-7", "integration.allow_unstable_servo=true"])
        assert small.servo_loop_gains["biaxial"] > 7 * base


_values = st.one_of(st.none(), st.booleans(), st.integers(-10**12, 10**12), st.floats(allow_nan=True),
                    st.text(max_size=8), st.lists(st.integers(), max_size=3))
_sections = st.sampled_from(["scene", "contact", "integration", "packing", "biaxial", "slip", "bogus"])
_fields = st.sampled_from(["particles", "d50", "kn", "dt", "friction", "seed", "strains", "x", "pressure"])


class TestFuzz:
    @settings(max_examples=150, deadline=None)
    @given(st.dictionaries(_sections, st.one_of(_values, st.dictionaries(_fields, _values, max_size=3)), max_size=3))
    def test_random_configs_validate_or_raise_config_error(self, data):
        try:
            cfg = build_config({"name": "fuzz", **data})
        except ConfigError as exc:
            assert str(exc)
        else:
            assert math.isfinite(cfg.integration.dt) and cfg.scene.particles >= 16
