"""The option declaration is the one source: parsing, errors, docs and cache keys follow it."""

import os
import re

import mitsuba as mi
import pytest

from rcq.errors import OptionError
from rcq.optics.transfer import LinearTF, WindowTF
from rcq.options import BY_NAME, CACHES, OPTIONS, RaycastOptions, markdown_table, plugin_table

README = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "README.md")

# A valid non-default value for every option, and the other options it needs to be valid.
CHANGED = {
    "order": ("pre", {"tf": "window", "tf_lo": 0.2, "tf_hi": 0.4}),
    "interpolation": ("goss", {"order": "pre", "tf": "window", "tf_lo": 0.2, "tf_hi": 0.4}),
    "samples_per_voxel": (4.0, {}),
    "termination": (0.0, {}),
    "tf": ("window", {"tf_lo": 0.2, "tf_hi": 0.4}),  # from Python, a TF object too (tested below)
    "tf_points": ("0 0 0 0 0; 1 1 1 1 1", {"tf": "linear"}),
    "tf_lo": (0.1, {"tf": "window", "tf_hi": 0.4}),
    "tf_hi": (0.5, {"tf": "window", "tf_lo": 0.2}),
    "tf_color": ((0.5, 0.5, 0.5), {"tf": "window", "tf_lo": 0.2, "tf_hi": 0.4}),
    "tf_alpha": (0.5, {"tf": "window", "tf_lo": 0.2, "tf_hi": 0.4}),
    "tf_outside_color": ((0.25, 0.25, 0.25), {"tf": "window", "tf_lo": 0.2, "tf_hi": 0.4}),
    "tf_iso": (0.75, {"tf": "levoy"}),
    "tf_radius": (2.0, {"tf": "levoy", "tf_iso": 0.3}),
    "kernel_tf": ("literal", {"tf": "linear", "tf_points": "0 0 0 0 0; 1 1 1 1 1"}),
    "shading": ("phong", {"tf": "window", "tf_lo": 0.2, "tf_hi": 0.4}),
    "ambient": (0.1, {}),
    "diffuse": (0.5, {}),
    "specular": (0.0, {}),
    "shininess": (8.0, {}),
    "compositing": ("back_to_front", {}),
    "accumulation_bits": (12, {}),
    "rounding": ("truncate", {}),
    "storage_bits": (8, {"order": "pre", "tf": "window", "tf_lo": 0.2, "tf_hi": 0.4}),
    "alpha_encoding": ("sqrt", {"order": "pre", "storage_bits": 8, "tf": "window", "tf_lo": 0.2, "tf_hi": 0.4}),
    "preintegration_table": (64, {}),
    "empty_space_skipping": (False, {}),
    "skip_gaps": (3, {}),
    "data_format": ("float16", {}),
    "jitter": (True, {}),
    "shadow_samples_per_voxel": (1.0, {}),
    "env_samples": (2, {}),
    "opacity_correction": (False, {}),
    "opacity_unit_distance": (1.0, {"tf": "window", "tf_lo": 0.2, "tf_hi": 0.4}),
    "opacity_aov": (True, {}),
    "hide_emitters": (True, {}),
    "surfaces": ("none", {}),
    "volume_tf": ('{"right": {"tf": "window", "tf_lo": 0.2, "tf_hi": 0.4}}', {}),
    "error_target": (1.0 / 255.0, {}),
    "max_depth": (2, {}),  # (review311: checked at the render against the scene; no cache depends on it)
}


def test_every_option_has_a_test_value():
    assert set(CHANGED) == set(BY_NAME)


def test_readme_option_table_is_the_declaration():
    text = open(README, encoding="utf-8").read()
    m = re.search(r"<!-- options: generated[^\n]*-->\n(.*?)\n<!-- options: end -->", text, re.S)
    assert m, "README lacks the generated option table (python -m rcq.options)"
    assert m.group(1) == markdown_table(), "README's option table is stale: paste `python -m rcq.options`"


def test_plugin_docstring_holds_every_option():
    from rcq.plugins.raycast import RaycastIntegrator

    assert plugin_table() in RaycastIntegrator.__doc__
    for o in OPTIONS:
        assert f" * - {o.name}\n" in RaycastIntegrator.__doc__


def test_defaults_are_valid_and_match_the_declaration():
    opts = RaycastOptions()
    for o in OPTIONS:
        assert opts.values[o.name] == o.default, o.name
    assert opts.tf is None and opts.physical  # tf='none': physical mode


@pytest.mark.parametrize("name", sorted(CHANGED))
def test_xml_and_python_agree_on_every_option(name):
    value, needs = CHANGED[name]
    py = RaycastOptions(**needs, **{name: value})
    props = mi.Properties("raycast")
    for k, v in {**needs, name: value}.items():
        props[k] = mi.ScalarColor3f(*v) if isinstance(v, tuple) else v
    xml = RaycastOptions.parse(props)
    assert py == xml and xml.values[name] == value


@pytest.mark.parametrize("name", sorted(CHANGED))
def test_cache_keys_follow_what_an_option_affects(name):
    # Changing one option changes exactly the keys of the caches its
    # declaration says it affects (none other: no stale or needless rebuilds).
    value, needs = CHANGED[name]
    changed = RaycastOptions(**needs, **{name: value})
    if name == "tf":
        base = changed.with_(tf=WindowTF(0.2, 0.5))  # another window
    elif BY_NAME[name].default is None:
        other = {"tf_points": "0 0 0 0 0; 1 1 1 1 0.5", "volume_tf": '{"left": "a.json"}', "max_depth": -1}
        base = changed.with_(**{name: other.get(name, 0.3)})
    else:
        base = RaycastOptions(**needs)
    assert base.values[name] != changed.values[name] or name == "tf"
    for cache in CACHES:
        moved = base.key(cache) != changed.key(cache)
        assert moved == (cache in BY_NAME[name].affects), (name, cache)


def test_set_options_takes_xml_names_with_xml_errors():
    integ = mi.load_dict({"type": "raycast"})
    integ.set_options(tf="linear", tf_points="0 0 0 0 0; 1 1 1 1 0.5", samples_per_voxel=8)
    assert integ.options.samples_per_voxel == 8.0 and isinstance(integ.options.tf, LinearTF)
    with pytest.raises(OptionError, match="unknown option.*'samples_per_voxle'.*known: "):
        integ.set_options(samples_per_voxle=8)
    with pytest.raises(OptionError, match="'samples_per_voxel' must lie in \\[0.5, 64\\] \\(got 100\\)"):
        integ.set_options(samples_per_voxel=100)
    assert integ.options.samples_per_voxel == 8.0  # a refused change leaves the options as they were


def test_a_new_tf_drops_the_old_tfs_parameters():
    opts = RaycastOptions(tf="window", tf_lo=0.1, tf_hi=0.2)
    assert opts.with_(tf=WindowTF(0.3, 0.4)).tf == WindowTF(0.3, 0.4)
    assert opts.with_(tf="none").tf is None
    with pytest.raises(OptionError, match="'tf_lo' given with a transfer-function object"):
        RaycastOptions(tf=WindowTF(0.3, 0.4), tf_lo=0.1)


@pytest.mark.parametrize("name, value, words", [
    ("accumulation_bits", 2.5, "'accumulation_bits' must be an integer (got 2.5)"),
    ("accumulation_bits", 40, "must be 0 (float) or an integer from 1 to 32"),
    ("jitter", "yes", "'jitter' must be true or false (got 'yes')"),
    ("tf_color", "1 2", "'tf_color' must be one or three finite numbers"),
    ("order", 3, "'order' must be a string (got 3)"),
    ("termination", float("nan"), "'termination' must be finite"),
])
def test_bad_values_name_the_option(name, value, words):
    with pytest.raises(OptionError) as err:
        RaycastOptions(**{name: value})
    assert words in str(err.value)
