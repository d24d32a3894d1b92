"""The plugin registry: discovery, lazy factories, and the unknown / duplicate / incompatible errors."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass

import pytest

import lcdzoo
from lcdzoo.api import BOW, DENSE, PartConfig
from lcdzoo.errors import DuplicatePartError, IncompatibleError, PluginError, UnknownPartError
from lcdzoo.registry import build_registry


class BowPlugin:
    """A third-party-style plugin object registering a bag-of-words pair."""

    @lcdzoo.hookimpl
    def lcdzoo_register_descriptors(self, registry):
        registry.add("words", "collections:OrderedDict", produces=BOW)

    @lcdzoo.hookimpl
    def lcdzoo_register_indexes(self, registry):
        registry.add("word_index", "collections:OrderedDict", accepts=BOW)


class Clash:
    @lcdzoo.hookimpl
    def lcdzoo_register_descriptors(self, registry):
        registry.add("thumbnail", "collections:OrderedDict", produces=DENSE)


class Misspelt:
    @lcdzoo.hookimpl
    def lcdzoo_register_descriptor(self, registry):  # missing "s"
        pass


def test_builtins_come_through_entry_points():
    r = build_registry()
    assert "thumbnail" in r.names("descriptor")
    assert "faiss_flat" in r.names("index")
    assert {"kitti", "folder", "traverses"} <= set(r.names("dataset"))
    assert r.get("descriptor", "thumbnail").provider == "lcdzoo"


def test_without_entry_points_nothing_is_registered():
    r = build_registry(entry_points=False)
    assert r.names("descriptor") == []


def test_unknown_name_lists_and_suggests():
    r = build_registry()
    with pytest.raises(UnknownPartError) as err:
        r.get("descriptor", "thumbnial")
    assert "Did you mean 'thumbnail'" in str(err.value)
    assert "Available: " in str(err.value)


def test_duplicate_names_both_providers():
    with pytest.raises(DuplicatePartError) as err:
        build_registry(plugins=[Clash()])
    message = str(err.value)
    assert "'thumbnail'" in message and "'lcdzoo'" in message and "'tests'" in message


def test_incompatible_combination_says_what_works():
    r = build_registry(plugins=[BowPlugin()])
    with pytest.raises(IncompatibleError) as err:
        r.check_compatible("words", "faiss_flat")
    assert "bag-of-words" in str(err.value) and "'word_index'" in str(err.value)
    with pytest.raises(IncompatibleError) as err:
        r.check_compatible("thumbnail", "word_index")
    assert "'faiss_flat'" in str(err.value)
    r.check_compatible("words", "word_index")


def test_misspelt_hook_is_caught():
    with pytest.raises(PluginError, match="does not define"):
        build_registry(entry_points=False, plugins=[Misspelt()])


def test_bad_registrations_are_rejected():
    @dataclass
    class NotAPartConfig:
        x: int = 1

    class BadName:
        @lcdzoo.hookimpl
        def lcdzoo_register_descriptors(self, registry):
            registry.add("Bad-Name", "a:b", produces=DENSE)

    class BadConfig:
        @lcdzoo.hookimpl
        def lcdzoo_register_descriptors(self, registry):
            registry.add("ok", "a:b", config=NotAPartConfig, produces=DENSE)

    class NoVectors:
        @lcdzoo.hookimpl
        def lcdzoo_register_indexes(self, registry):
            registry.add("ok", "a:b")

    for plugin, text in ((BadName(), "[a-z0-9_]"), (BadConfig(), "PartConfig"), (NoVectors(), "accepts=")):
        with pytest.raises(PluginError, match=text.replace("[", r"\[").replace("]", r"\]")):
            build_registry(entry_points=False, plugins=[plugin])


def test_config_is_validated_against_the_dataclass():
    @dataclass
    class Cfg(PartConfig):
        size: int = 3

    class P:
        @lcdzoo.hookimpl
        def lcdzoo_register_descriptors(self, registry):
            registry.add("sized", lambda cfg: cfg, config=Cfg, produces=DENSE)

    spec = build_registry(entry_points=False, plugins=[P()]).get("descriptor", "sized")
    assert spec.create({"size": 7}).size == 7
    assert spec.create().name == "sized"
    with pytest.raises(Exception, match="invalid configuration for descriptor 'sized'"):
        spec.create({"size": "large"})


def test_registering_imports_nothing_heavy():
    code = (
        "import sys; from lcdzoo.registry import build_registry; r = build_registry(); "
        "heavy = [m for m in ('faiss', 'torch', 'cv2', 'timm', 'hydra') if m in sys.modules]; "
        "print(heavy)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_importing_lcdzoo_does_no_work():
    code = "import sys, lcdzoo, lcdzoo.api; print(sorted(m for m in sys.modules if m.startswith('lcdzoo_')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "[]"


def test_a_broken_package_is_skipped_with_a_warning(tmp_path, monkeypatch, capsys):
    """An installed package whose entry point cannot be imported must not stop every command."""
    dist = tmp_path / "broken_plugin-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugin\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[lcdzoo]\nbroken = no_such_module_anywhere.plugin\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delenv("LCDZOO_STRICT_PLUGINS", raising=False)
    r = build_registry()
    assert "thumbnail" in r.names("descriptor")
    assert "broken-plugin" in capsys.readouterr().err
    with pytest.raises(UnknownPartError, match="failed to load: 'broken' of package 'broken-plugin'"):
        r.get("descriptor", "hog")
    with pytest.raises(PluginError, match="no_such_module_anywhere"):
        build_registry(strict=True)


def test_a_missing_required_field_is_named():
    from lcdzoo.errors import ConfigError

    with pytest.raises(ConfigError, match=r"dataset 'kitti' needs dataset.root=VALUE"):
        build_registry().get("dataset", "kitti").create({})
