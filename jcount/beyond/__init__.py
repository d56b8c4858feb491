"""Beyond the paper (decisions.md "Beyond the paper"; SPEC 11): analyses of a study's final
networks (kept by the run, ``cache.load_final``), on the standard test set of its main
training, seed by seed: the puppet-incorrect condition (``model.puppet``), the anatomy
of counting errors (``beyond.anatomy``) and Hidden 4 over a count (principal components).
``jcount beyond RUN_DIR`` writes them (``beyond_report``); nothing here retrains."""
from __future__ import annotations

import functools
import sys

import jax
import jax.numpy as jnp
import numpy as np

from jcount import JcountError
from jcount.beyond import anatomy
from jcount.beyond.trace import trace
from jcount.engine import cache, learning, programs
from jcount.engine.data import seed_keys, test_sets
from jcount.engine.evaluation import render_test
from jcount.findings import analysis
from jcount.model import puppet
from jcount.scene.skills import COUNTING, skill_id
from jcount.scene import render
from jcount.scene.layouts import Layouts, numerosity

# Hidden 4's trajectories: the three counting skills, and recitation (the words without
# balls) beside them.
PCA_SKILLS = COUNTING + ("recitation",)
N_COMPONENTS = 3
LAGS = np.arange(-14, 15)                        # first word error - first pointing error
OFFSETS = np.arange(-3, 4)                       # final word - n, clipped


def rate(num, den):
    """Per seed, the mean over the numerosities that have sequences of num / den
    ([..., 10] each)."""
    with np.errstate(all="ignore"):
        r = num / den
    return np.nanmean(np.where(den > 0, r, np.nan), axis=-1)


def wrong_after(cross: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per seed, from the first-pointing-error by word-error table [S, 6, 6]: the share
    of counts wrong after a pointing error, and without one."""
    with np.errstate(all="ignore"):
        wrong_if = lambda rows: cross[..., rows, 1:].sum((-1, -2)) / cross[..., rows, :].sum((-1, -2))
        return wrong_if(slice(1, None)), wrong_if(slice(0, 1))


def check_run(run: analysis.Run) -> None:
    """Before any compile: the run has one network per seed to analyse."""
    if run.config.main.search:
        raise JcountError(
            f"{run.path} is a length search: it keeps no final networks (one per length "
            f"would be too many); run the study at one length, e.g. Study 3 at its "
            f"chosen L: jcount study jcount/studies/study3_chosen.toml --scale "
            f"{run.config.scale} --seeds {len(run.seeds)}")


def final_networks(run: analysis.Run, rerun: str, seeds=None):
    """The run's final networks (of ``seeds``, default all) from the cache or the ones
    the run folder keeps (``cache.load_final``), checked to be the run's: evaluated on
    the main training's standard test set they give its last recorded accuracies."""
    cfg = run.config
    seeds = run.seeds if seeds is None else [int(s) for s in seeds]
    params = cache.load_final(cfg, seeds, rerun=rerun, run_dir=run.path)
    scene = render.scene_of(cfg)
    test = main_test_set(cfg, seeds)
    acc = programs.make_evaluate(cfg)(params, scene, test, programs.render_tests()(
        scene, test), jnp.ones(len(seeds), bool), programs.net_values(cfg, len(seeds)))
    recorded = run.main["accuracy"][[run.seeds.index(s) for s in seeds], -1, 0]
    tol = accuracy_tolerance(cfg.test_batches)
    for i, s in enumerate(seeds):
        diff = np.abs(np.asarray(acc[i], np.float64) - recorded[i])
        if not np.all(diff <= tol):
            path = cache.final_path(cfg, s, run.path)
            raise JcountError(
                f"the final network of seed {s} ({path}) does not give {run.path}'s "
                f"recorded accuracies: {int((diff > tol).sum())} of {diff.size} differ, "
                f"by up to {diff.max():.3g} (float32 rounding on another CPU moves them "
                f"by at most {tol:.1g}); it is another run's network: delete {path} and "
                f"make it again: {rerun}")
    return params


def accuracy_tolerance(test_batches: int) -> float:
    """How far two correct evaluations of one network may differ on another CPU: each
    accuracy is a float32 mean of ``test_batches`` values in [0, 1], whose rounding
    (summed in any order, then divided) stays within test_batches * 2^-24 of the exact
    mean, so two of them within twice that; any other network moves a decision, and so
    an accuracy by at least 1 / (15 * test_batches) (one step of one sequence), 1e4 times
    more at the paper's 50 batches."""
    return 2 * test_batches * 2.0 ** -24


def main_test_set(cfg, seeds) -> Layouts:
    """The standard test set of the main training (``data.test_sets``): [S, n, 10, 11]."""
    return test_sets(cfg, seed_keys(seeds), len(cfg.pretraining))["all"]


@functools.lru_cache(maxsize=8)
def trace_program(net, hidden4: bool):
    """The jitted ``trace.trace`` of a network (one compile per network and flag)."""
    def run(params, scene, balls, seqs):
        return trace(params, net, scene, balls, seqs, hidden4=hidden4)
    return jax.jit(run)


def seed_analysis(cfg, params, scene, test: Layouts) -> dict[str, np.ndarray]:
    """Every analysis of one seed's network on its test set ``test`` [n, 10, 11]."""
    flat = Layouts(test.columns.reshape(-1, test.columns.shape[-1]),
                   test.keys.reshape(-1, test.keys.shape[-1]))
    balls = render_test(scene, test)
    balls = balls.reshape(-1, *balls.shape[2:])                            # [N, H, W]
    columns = np.asarray(flat.columns)
    n = np.asarray(numerosity(flat.columns))
    out = {}
    # the standard skills 3-6
    ids = jnp.asarray([skill_id(s) for s in PCA_SKILLS], jnp.int32)
    seqs = learning.sequences(learning.Batch(flat, ids))
    tr = jax.tree.map(np.asarray,
                      trace_program(cfg.network, True)(params, scene, balls, seqs))
    k = len(flat.columns)
    per = lambda a: a.reshape(len(PCA_SKILLS), k, *a.shape[1:])
    said, pointed, h = per(tr.said), per(tr.pointed), per(tr.hidden4)
    out.update(errors_of(said[:len(COUNTING)], pointed[0], columns, n))
    out.update(hidden4_of(h, n))
    # the puppet, correct and incorrect
    layout, error, at = puppet.enumerate_errors(n)
    pseqs = puppet.puppet_sequences(flat.columns, jnp.asarray(layout), jnp.asarray(error),
                                    jnp.asarray(at))
    pt = trace_program(cfg.network, False)(params, scene, balls, pseqs)
    out.update(puppet_of(np.asarray(pt.said), n[layout], error))
    return out


def errors_of(said, pointed, columns, n) -> dict[str, np.ndarray]:
    """The anatomy of one seed's errors: ``said`` [3 counting skills, N, 15]; ``pointed``
    [N, 15] in counting with pointing."""
    words = np.stack([anatomy.word_errors(s, n) for s in said])             # [3, N]
    kinds = np.stack([np.bincount(w[w >= 0], minlength=len(anatomy.WORD_ERRORS))
                      for w in words])                                     # [3, 5]
    p_step, p_kind = anatomy.first_point_error(pointed, columns)
    w_step = anatomy.first_word_error(said[0], n)
    cross = np.zeros((1 + len(anatomy.POINT_ERRORS), 1 + len(anatomy.WORD_ERRORS)),
                     np.int64)
    np.add.at(cross, (p_kind + 1, words[0] + 1), 1)
    both = (p_step >= 0) & (w_step >= 0)
    lags = np.bincount(np.clip(w_step[both] - p_step[both], LAGS[0], LAGS[-1]) - LAGS[0],
                       minlength=len(LAGS))
    own = anatomy.points_made(pointed, columns)
    wrong_pointed = (words[0] >= 0) & (p_step >= 0)
    return {"word_errors": kinds, "sequences": np.full(len(COUNTING), len(n)),
            "cross": cross, "lags": lags,
            "follows_own": np.array([np.sum(said[0][wrong_pointed, -1] == own[wrong_pointed]),
                                     np.sum(wrong_pointed)])}


def puppet_of(said, n, error) -> dict[str, np.ndarray]:
    """One seed's counts with the correct and the incorrect puppets: per error and
    numerosity, sequences right (all words), final answers right, final answers that
    follow the puppet (its points made); the final answer's offset from n; the words'
    errors."""
    shape = (len(puppet.ERRORS), 10)
    count = lambda mask: np.bincount(error * 10 + n - 1, weights=mask,
                                     minlength=30).reshape(shape)
    right = np.all(said == anatomy.count_targets(n), axis=1)
    final = said[:, -1]
    offsets = np.zeros((len(puppet.ERRORS), len(OFFSETS)), np.int64)
    np.add.at(offsets, (error, np.clip(final - n, OFFSETS[0], OFFSETS[-1]) - OFFSETS[0]), 1)
    words = anatomy.word_errors(said, n)
    kinds = np.zeros((len(puppet.ERRORS), len(anatomy.WORD_ERRORS)), np.int64)
    np.add.at(kinds, (error[words >= 0], words[words >= 0]), 1)
    return {"puppet_n": count(np.ones(len(n))), "puppet_right": count(right),
            "puppet_final": count(final == n),
            "puppet_follows": count(final == puppet.points_made(n, error)),
            "puppet_offsets": offsets, "puppet_word_errors": kinds}


def hidden4_of(h, n) -> dict[str, np.ndarray]:
    """Hidden 4 of one seed, ``h`` [skills, N, 15, h4] (``PCA_SKILLS``): its principal
    components over the counting steps of the three counting skills (the steps whose
    word is a new one, t < n: word t + 1), and each skill's mean at each word in them
    (recitation: t < 10). Returns the means' projections [skills, 10, 3], the explained
    variance ratios [3], Spearman's rho between word and the first component per skill
    (the component's sign: rho > 0 over the three counting skills), Spearman's rho
    between word and the distance from the state at "one" per skill, and the distance
    between two skills' means at the same word in units of one word's step."""
    from scipy import stats
    t = np.arange(h.shape[2])
    counting = t[None, :] < n[:, None]                                      # [N, 15]
    rec = np.broadcast_to(t[None, :] < 10, counting.shape)
    steps = [counting] * len(COUNTING) + [rec]
    means = np.stack([np.stack([h[i][mask & (t[None, :] == w - 1)].mean(axis=0)
                                for w in range(1, 11)]) for i, mask in enumerate(steps)])
    pool = np.concatenate([h[i][steps[i]] for i in range(len(COUNTING))])
    centre = pool.mean(axis=0)
    _, s, vt = np.linalg.svd(pool - centre, full_matrices=False)
    explained = (s ** 2 / np.sum(s ** 2))[:N_COMPONENTS]
    proj = (means - centre) @ vt[:N_COMPONENTS].T                          # [skills, 10, 3]
    words = np.arange(1, 11)
    pooled_rho = stats.spearmanr(np.tile(words, len(COUNTING)),
                                 proj[:len(COUNTING), :, 0].ravel())[0]
    if pooled_rho < 0:
        proj[..., 0] *= -1
    rho = np.array([stats.spearmanr(words, proj[i, :, 0])[0] for i in range(len(steps))])
    # the word against the distance from "one" (all of Hidden 4): an order that survives
    # a bent line (the means lie on an arc over components 1-2)
    far = np.linalg.norm(means - means[:, :1], axis=-1)                    # [skills, 10]
    rho_far = np.array([stats.spearmanr(words, far[i])[0] for i in range(len(steps))])
    step = np.linalg.norm(np.diff(means, axis=1), axis=-1).mean(axis=1)    # [skills]
    pairs = [(a, b) for a in range(len(steps)) for b in range(a + 1, len(steps))]
    apart = np.array([np.linalg.norm(means[a] - means[b], axis=-1).mean() /
                      (0.5 * (step[a] + step[b])) for a, b in pairs])
    return {"h4_means": proj, "h4_explained": explained, "h4_rho": rho,
            "h4_rho_far": rho_far, "h4_apart": apart}


def analyse(run: analysis.Run, rerun: str, progress: bool = True) -> dict[str, np.ndarray]:
    """Every seed's analyses, stacked over seeds (leading axis)."""
    check_run(run)
    params = final_networks(run, rerun)
    cfg, seeds = run.config, run.seeds
    scene = render.scene_of(cfg)
    test = main_test_set(cfg, seeds)
    from tqdm import tqdm
    per_seed = []
    for i in tqdm(range(len(seeds)), desc="beyond the paper", unit="seed",
                  disable=not progress, file=sys.stderr):
        one = jax.tree.map(lambda a, i=i: a[i], params)
        per_seed.append(seed_analysis(cfg, one, scene,
                                      jax.tree.map(lambda a, i=i: a[i], test)))
    return {k: np.stack([d[k] for d in per_seed]) for k in per_seed[0]}
