"""The statistics over seeds of ``jcount beyond``'s per-seed measures (design.md "Beyond
the paper"): each condition's mean with its 95 % CI, paired t-tests between conditions,
the anatomy of counting errors and Hidden 4's ordering of the numerosities."""
from __future__ import annotations

import numpy as np

from jcount import beyond
from jcount.beyond import anatomy
from jcount.findings import analysis
from jcount.model import puppet
from jcount.scene import skills
from jcount.scene.skills import COUNTING

LABEL = skills.field_of("label", COUNTING + ("recitation",))
NUMEROSITIES = np.arange(1, 11)


def mci(x) -> dict:
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    if not len(x):
        return {"mean": float("nan"), "ci": float("nan"), "seeds": 0}
    m, h = analysis.mean_ci(x)
    return {"mean": float(m), "ci": float(h), "seeds": int(len(x))}


def paired(a, b) -> dict:
    from scipy import stats
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 2 or np.allclose(a[ok], b[ok]):
        return {"t": float("nan"), "df": int(ok.sum()) - 1, "p": float("nan")}
    t, p = stats.ttest_rel(a[ok], b[ok])
    return {"t": float(t), "df": int(ok.sum()) - 1, "p": float(p)}


def puppet_statistics(r: dict) -> dict:
    """Per error: number accuracy, final answers right and following the puppet (each
    seed's mean over the numerosities the error is possible at), against the correct
    puppet on those numerosities (paired over seeds)."""
    n, out = r["puppet_n"], {}
    for e, name in enumerate(puppet.ERRORS):
        on = n[:, e] > 0                                        # [S, 10]
        row = {}
        for what in ("right", "final", "follows"):
            mine = beyond.rate(r[f"puppet_{what}"][:, e], n[:, e])
            row[what] = mci(mine)
            if e:
                base = beyond.rate(np.where(on, r[f"puppet_{what}"][:, 0], 0),
                             np.where(on, n[:, 0], 0))
                row[f"{what}_correct_puppet"] = mci(base)
                row[f"{what}_vs_correct"] = paired(mine, base)
        offsets = r["puppet_offsets"][:, e].sum(axis=0)
        row["final_minus_n"] = {str(o): float(c / max(offsets.sum(), 1))
                                for o, c in zip(beyond.OFFSETS, offsets)}
        kinds = r["puppet_word_errors"][:, e].sum(axis=0)
        row["wrong_by_kind"] = dict(zip(anatomy.WORD_ERRORS,
                                        (kinds / max(kinds.sum(), 1)).tolist()))
        row["wrong"] = float(kinds.sum() / max(n[:, e].sum(), 1))
        row["sequences_per_seed"] = int(n[0, e].sum())
        out[name] = row
    return out


def anatomy_statistics(r: dict) -> dict:
    """Word errors per counting skill (shares of the wrong sequences, all seeds
    pooled), and in counting with pointing, the pointing errors beside them."""
    out = {}
    for i, skill in enumerate(COUNTING):
        kinds = r["word_errors"][:, i]
        total = kinds.sum()
        out[skill] = {"wrong": float(total / r["sequences"][:, i].sum()),
                      "by_kind": dict(zip(anatomy.WORD_ERRORS,
                                          (kinds.sum(0) / max(total, 1)).tolist()))}
    cross = r["cross"]                                          # [S, 6 point, 6 word]
    pooled = cross.sum(0)
    rows = ["none"] + list(anatomy.POINT_ERRORS)
    cols = ["right"] + list(anatomy.WORD_ERRORS)
    after_error, after_none = beyond.wrong_after(cross)       # [S] each
    lags = r["lags"].sum(0)
    both = max(lags.sum(), 1)
    at = lambda lag: float(lags[list(beyond.LAGS).index(lag)] / both)
    follows = r["follows_own"].sum(0)
    out["pointing"] = {
        "cross": {p: dict(zip(cols, map(int, pooled[i]))) for i, p in enumerate(rows)},
        "sequences_with_pointing_error": float(pooled[1:].sum() / pooled.sum()),
        "wrong_after_pointing_error": mci(after_error),
        "wrong_without_pointing_error": mci(after_none),
        "wrong_after_vs_without": paired(after_error, after_none),
        "lag": {"same_step": at(0), "next_step": at(1),
                "word_first": float(lags[beyond.LAGS < 0].sum() / both),
                "later": float(lags[beyond.LAGS > 1].sum() / both),
                "sequences": int(lags.sum())},
        "final_is_own_points": float(follows[0] / max(follows[1], 1)),
        "wrong_with_pointing_error": int(follows[1]),
    }
    return out


def hidden4_statistics(r: dict) -> dict:
    names = list(beyond.PCA_SKILLS)
    rho = r["h4_rho"]
    pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]
    return {
        "explained": [mci(r["h4_explained"][:, c]) for c in range(beyond.N_COMPONENTS)],
        "rho": {s: dict(mci(rho[:, i]), above_0_9=float(np.mean(rho[:, i] > 0.9)))
                for i, s in enumerate(names)},
        "rho_far": {s: dict(mci(r["h4_rho_far"][:, i]),
                            above_0_9=float(np.mean(r["h4_rho_far"][:, i] > 0.9)))
                    for i, s in enumerate(names)},
        "rho_pointing_vs_no_pointing": paired(rho[:, 0], rho[:, 1]),
        "apart": {f"{a}-{b}": mci(r["h4_apart"][:, k]) for k, (a, b) in enumerate(pairs)},
    }


def statistics(r: dict) -> dict:
    return {"puppet": puppet_statistics(r), "anatomy": anatomy_statistics(r),
            "hidden4": hidden4_statistics(r)}
