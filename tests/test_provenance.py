"""Every committed result names the command and the commit that made it
(results/provenance.toml)."""
import json
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
ENTRIES = tomllib.loads((RESULTS / "provenance.toml").read_text())
# current: the recorded commit's code makes it, and the code it runs has not changed
# since in what decides the result; measurement: a timing on the machine it names;
# superseded: made before a change of a default (`superseded_by`, a later commit) that
# its command now follows, its config.toml keeping the values it was made with, until
# its rerun replaces it
STATUSES = ("current", "measurement", "superseded")


def _git(*args) -> subprocess.CompletedProcess:
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True)


def _result_files() -> list[str]:
    """The files under results/ that git would commit: tracked, or new and not ignored.
    A run git ignores (the README's main job writes results/study2-quick/) is not a
    result. Without git, every file there."""
    listed = _git("ls-files", "-z", "--cached", "--others", "--exclude-standard", "results")
    if shutil.which("git") is None or listed.returncode != 0:
        return [p.relative_to(RESULTS).as_posix() for p in RESULTS.rglob("*") if p.is_file()]
    return [f.removeprefix("results/") for f in listed.stdout.split("\0")
            if f and (ROOT / f).is_file()]


def _committed_results() -> set[str]:
    """The results of the checkout: its files under results/, each named by the entry
    that covers it (the deepest listed folder above it, or the file itself)."""
    files = [f for f in _result_files() if f != "provenance.toml"]
    out = set()
    for f in files:
        owners = [e for e in ENTRIES if f == e or f.startswith(e + "/")]
        out.add(max(owners, key=len) if owners else f)
    return out


def test_every_result_is_listed_with_its_command():
    assert _committed_results() <= set(ENTRIES), (
        f"not in results/provenance.toml: {sorted(_committed_results() - set(ENTRIES))}")
    for name, e in ENTRIES.items():
        assert (RESULTS / name).exists(), f"provenance lists {name}, which is not there"
        assert e["command"].split()[0] in ("jcount", "python", "rm"), name
        assert e["status"] in STATUSES, name
        assert (e["status"] == "superseded") == ("superseded_by" in e), name


def _full_history() -> bool:
    return (shutil.which("git") is not None and _git("rev-parse", "HEAD").returncode == 0
            and _git("rev-parse", "--is-shallow-repository").stdout.strip() == "false")


@pytest.mark.skipif(not _full_history(), reason="needs the repository's whole history")
def test_each_commit_is_in_the_history_and_summaries_agree():
    for name, e in ENTRIES.items():
        full = _git("rev-parse", "--verify", "-q", e["commit"] + "^{commit}").stdout.strip()
        assert full, f"{name}: commit {e['commit']} is not in this repository"
        assert _git("merge-base", "--is-ancestor", full, "HEAD").returncode == 0, name
        if e["status"] == "superseded":
            later = _git("rev-parse", "--verify", "-q",
                         e["superseded_by"] + "^{commit}").stdout.strip()
            assert later and later != full, (name, e["superseded_by"])
            assert _git("merge-base", "--is-ancestor", full, later).returncode == 0, name
        summary = RESULTS / name / "summary.json"
        if summary.exists():
            recorded = json.loads(summary.read_text()).get("commit")
            if recorded:                       # summaries written since they record it
                assert full.startswith(recorded.split("+")[0]), (name, recorded)
