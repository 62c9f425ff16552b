"""The documentation site: it builds with warnings as errors, and every page's examples run.

The tutorials (``docs/tutorials/*.md``) are doctest sessions: their ``>>>``
examples, including the shell commands they run through ``subprocess``, are
executed here, so that a broken tutorial fails the test suite. The other pages
with ``>>>`` examples (the env and replay pages) are run the same way.
"""

import doctest
import importlib.util
import logging
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
TUTORIALS = sorted((DOCS / "tutorials").glob("*.md"))
EXAMPLE = re.compile(r"^\s*>>> ", re.MULTILINE)
PAGES = sorted(p for p in DOCS.rglob("*.md") if EXAMPLE.search(p.read_text(encoding="utf-8")))
FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
# what `pip install -e ".[docs]"` brings: mkdocs, mkdocs-material, mkdocstrings[python]
SITE_MODULES = ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers.python")


def _missing_site_modules() -> list[str]:
    missing = []
    for name in SITE_MODULES:
        try:
            found = importlib.util.find_spec(name) is not None
        except ModuleNotFoundError:  # the parent package of a dotted name is absent
            found = False
        if not found:
            missing.append(name)
    return missing


class TestSite:
    def test_builds_with_warnings_as_errors(self, tmp_path):
        missing = _missing_site_modules()
        if missing:
            pytest.skip(f"{', '.join(missing)} not installed: pip install -e '.[docs]'")
        site = tmp_path / "site"
        where = ["--config-file", str(ROOT / "mkdocs.yml"), "--site-dir", str(site)]
        out = subprocess.run(
            [sys.executable, "-m", "mkdocs", "build", "--strict", *where],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=600,
            env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
        )
        assert out.returncode == 0, out.stderr[-4000:]
        assert (site / "index.html").is_file()
        for page in TUTORIALS:
            assert (site / "tutorials" / page.stem / "index.html").is_file(), page.name
        # the API reference is generated from the docstrings, one entry per public name
        api = (site / "api" / "data" / "index.html").read_text(encoding="utf-8")
        assert "agv_torchrl.data.rank.sampler.RankPrioritizedSampler" in api

    def test_every_page_is_in_the_navigation(self):
        nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
        pages = sorted(str(p.relative_to(DOCS)) for p in DOCS.rglob("*.md"))
        assert pages, "no pages under docs/"
        assert [p for p in pages if p not in nav] == []


class TestExamples:
    def test_every_tutorial_is_a_doctest_session(self):
        assert len(TUTORIALS) >= 5
        assert [p for p in TUTORIALS if p not in PAGES] == []

    @pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(DOCS)) for p in PAGES])
    def test_page_examples_run(self, page):
        # pages quiet TorchRL's logger; restore it for the tests that follow in this process
        torchrl_log = logging.getLogger("torchrl")
        level = torchrl_log.level
        try:
            result = doctest.testfile(
                str(page), module_relative=False, optionflags=FLAGS, encoding="utf-8"
            )
        finally:
            torchrl_log.setLevel(level)
        assert result.attempted > 0, f"{page.name} has no >>> examples"
        assert result.failed == 0, (
            f"{result.failed} of {result.attempted} examples of {page.name} failed "
            "(doctest's report is in the captured stdout)"
        )
