"""``jcount paper``: the whole protocol in one command equals the studies run one by one
(bit for bit), resumes a study killed in it, keeps what is complete, refuses a folder
that holds another run before anything compiles, and its findings table is
results/README.md's."""
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from jcount import JcountError, cli
from jcount.studies import paper, run

sys.path.insert(0, str(Path(__file__).parent))
from helpers import tiny

# the slow tier (an integration module): `pytest -m "not slow"` leaves it out
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]


def _configs():
    return {1: tiny(study=1), 2: tiny(study=2), 3: tiny(study=3)}


def _pre():
    return dataclasses.replace(tiny(study=1), main=None)


def _metrics(path):
    with np.load(path / "metrics.npz") as z:
        return {k: z[k] for k in z.files}


def _same(a, b):
    ma, mb = _metrics(a), _metrics(b)
    assert ma.keys() == mb.keys()
    for k in ma:
        np.testing.assert_array_equal(ma[k], mb[k], err_msg=k)


@pytest.fixture(scope="module")
def whole(cache, tmp_path_factory):
    """The tiny protocol of seed 0 by ``jcount paper``, its Study 2 killed after one
    chunk by a first attempt and resumed by the second."""
    out = tmp_path_factory.mktemp("paper")
    names = paper.folder_names("quick")
    with pytest.raises(run.RunInterrupted):
        run.run_study(_configs()[2], [0], out / names[2], progress=False, stop_after=1)
    index = paper.run_paper([0], out, "quick", progress=False, configs=_configs(),
                            pretraining=_pre())
    return out, index


def test_paper_equals_the_studies_one_by_one(whole, tmp_path):
    out, index = whole
    names = paper.folder_names("quick")
    for n in (1, 2):       # (Study 3 is run_study's too; alone it is run_study's tests')
        alone = tmp_path / f"alone{n}"
        run.run_study(_configs()[n], [0], alone, progress=False)
        _same(out / names[n], alone)                  # Study 2's was resumed
    assert all((out / names[n] / "report.md").exists() for n in (1, 2, 3))
    # where the time went adds up to the run's wall time
    summary = json.loads((out / names[3] / "summary.json").read_text())
    spent = summary["time_s"]
    assert {"train", "evaluate"} <= set(spent["main"]) <= set(paper.KINDS)
    assert sum(map(sum, (p.values() for p in spent.values()))) == pytest.approx(
        summary["wall_s"], abs=0.5)
    text = index.read_text()
    assert "Where the time went" in text
    assert "## The paper's findings, here" in text
    assert text.count("| Study 3 |") >= 3             # its search, its findings
    assert (out / names["pretraining"] / "summary.json").exists()


def test_paper_keeps_what_is_complete_and_refuses_another_run(whole, tmp_path, monkeypatch):
    out, _ = whole
    names = paper.folder_names("quick")
    before = {n: (out / names[n] / "metrics.npz").stat().st_mtime_ns for n in (1, 2, 3)}
    # complete: nothing trains again (it would fail here: nothing may compile)
    monkeypatch.setattr(run, "run_study", lambda *a, **k: pytest.fail("trained again"))
    paper.run_paper([0], out, "quick", progress=False, configs=_configs(),
                    pretraining=_pre())
    assert {n: (out / names[n] / "metrics.npz").stat().st_mtime_ns
            for n in (1, 2, 3)} == before
    # another seed set, another config: refused, naming the folder
    with pytest.raises(JcountError, match=r"holds another pre-training"):
        paper.run_paper([1], out, "quick", progress=False, configs=_configs(),
                        pretraining=_pre())
    other = dict(_configs())
    other[1] = dataclasses.replace(other[1], main=dataclasses.replace(other[1].main,
                                                                      eta_num=0.5))
    with pytest.raises(JcountError, match=rf"{names[1]} holds a complete run of another "
                                          r"config"):
        paper.run_paper([0], out, "quick", progress=False, configs=other,
                        pretraining=_pre())
    (tmp_path / "file").write_text("")
    assert cli.main(["paper", "--out", str(tmp_path / "file"), "--quiet"]) == 2


def test_findings_table_rows(whole):
    """Each study's rows are its report's findings, "yes" exactly where they hold."""
    from jcount.findings import analysis, report
    out, _ = whole
    names = paper.folder_names("quick")
    table = paper.findings_table(out, "quick", _configs(), _pre())
    assert table[0] == "| " + " | ".join(paper.HEADER) + " |"
    # against the packaged quick studies (not what made these folders) every row says so
    other = paper.findings_table(out, "quick")
    assert all(f"({paper.OTHER_VALUES})" in r for r in other[2:]) and len(other) == len(table)
    for n in (1, 2, 3):
        st = analysis.study_statistics(analysis.load_run(out / names[n]))
        at = st["by_length"][str(st["chosen_length"])]
        found = report.findings(n, at)
        assert [f.id for f in found] == [k for k, of in report.FINDINGS.items() if n in of]
        for f in found:
            row = next(r for r in table if r.startswith(f"| Study {n} | {f.statement} |"))
            assert row.endswith(f"| {'yes' if f.holds else 'no'} |"), row


def test_pretraining_and_kept_rows_by_hand():
    summary = {"gesture_pretraining": {"number": {"do_nothing": 1.0, "recitation": 0.0},
                                       "gesture": {"pointing": 0.5}},
               "recitation_pretraining": {"number": {"do_nothing": 0.99, "recitation": 0.97},
                                          "gesture": {"pointing": 0.94}},
               "seeds": 2}
    (row,) = paper.pretraining_rows(summary)
    assert row[4] == "do-nothing yes, pointing no, recitation yes"
    assert "pointing 94.0 %" in row[3] and "gesture pretraining: 50.0 %" in row[3]
    v = lambda end, low, later: {"start": 1.0, "end": end, "lowest": low, "lowest_at": 50,
                                 "lowest_from": 200, "lowest_later": later,
                                 "lowest_later_at": 400}
    kept = {"do_nothing number": v(1.0, 0.96, 0.97), "do_nothing gesture": v(1.0, 1.0, 1.0),
            "pointing gesture": v(0.9, 0.2, 0.6), "recitation number": v(1.0, 0.5, 0.96)}
    st = {"chosen_length": 4, "by_length": {"4": {"kept_skills": kept}}}
    (row,) = paper.kept_rows({2: st})
    assert row[4] == ("at the end: no (pointing); from 200 on: no (pointing); "
                      "throughout: no (pointing, recitation)")
    assert "pointing 90.0 % at the end, lowest 20.0 % at 50, from 200 on 60.0 %" \
        in row[3]


def test_readme_findings_table_is_generated_from_results():
    """results/README.md's table is ``jcount paper``'s, from the committed studies."""
    assert (paper.readme_table(ROOT / "results" / "README.md")
            == paper.findings_table(ROOT / "results"))
