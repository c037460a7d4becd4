"""The numba cache directory follows the sources: an edit anywhere gives a fresh cache."""
from __future__ import annotations

import os

import pytest

from foundation import numba_cache as nc


@pytest.fixture
def tree(tmp_path, monkeypatch):
    for pkg in nc.PACKAGES:
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text(f'"""{pkg}"""\n')
    (tmp_path / "models" / "kernel.py").write_text("X = 1\n")
    monkeypatch.setattr(nc, "ROOT", tmp_path)
    nc.source_key.cache_clear()
    yield tmp_path
    nc.source_key.cache_clear()


def test_key_changes_with_any_source_and_only_then(tree):
    k0 = nc.source_key()
    nc.source_key.cache_clear()
    assert nc.source_key() == k0                       # same bytes, same key
    (tree / "models" / "kernel.py").write_text("X = 2\n")
    nc.source_key.cache_clear()
    k1 = nc.source_key()
    assert k1 != k0
    (tree / "realtime" / "helper.py").write_text("Y = 1\n")   # a new module counts too
    nc.source_key.cache_clear()
    assert nc.source_key() not in (k0, k1)
    (tree / "README.md").write_text("docs")            # not a source of the packages
    k2 = nc.source_key()
    nc.source_key.cache_clear()
    assert nc.source_key() == k2


def test_configure_exports_one_directory_under_the_base_and_is_idempotent(tree, tmp_path, monkeypatch):
    from numba.core import config

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "base"))
    monkeypatch.setattr(config, "CACHE_DIR", config.CACHE_DIR)   # restored after the test
    first = nc.configure()
    assert first == str(tmp_path / "base" / (nc.PREFIX + nc.source_key()))
    assert os.environ["NUMBA_CACHE_DIR"] == first and config.CACHE_DIR == first
    assert nc.configure() == first                     # a child process or a second package: no nesting


def test_the_running_process_uses_a_keyed_directory():
    """(Not compared with a key computed now: the sources may have changed since this process began.)"""
    import re

    from numba.core import config

    assert re.fullmatch(nc.PREFIX + "[0-9a-f]{16}", os.path.basename(config.CACHE_DIR))
    assert os.environ["NUMBA_CACHE_DIR"] == config.CACHE_DIR


def test_without_numba_cache_dir_the_user_cache_is_the_base(tree, tmp_path, monkeypatch):
    from numba.core import config

    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setattr(config, "CACHE_DIR", config.CACHE_DIR)
    target = nc.configure()
    assert target == str(tmp_path / "xdg" / "rig" / "numba" / (nc.PREFIX + nc.source_key()))
    assert os.environ["NUMBA_CACHE_DIR"] == target
