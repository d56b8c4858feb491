"""See a count (decisions.md "See a count"): one episode of a run's final network,
step by step: the camera image with the hand it drew (and the puppet's), the word it
said and the target word, the column it pointed at and the target column, the first
wrong step, and its gesture output's joints against the target's. The episode is the
evaluation's own closed loop (``trace.trace``), not a second implementation; the frames
are composed from the hands that loop drew. ``show()`` returns the contact sheet as a
figure (the notebooks); ``jcount show`` writes it as a PNG and the episode as a GIF."""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jcount import JcountError, beyond
from jcount.engine import learning
from jcount.findings import analysis, report
from jcount.model import network
from jcount.scene import camera, render
from jcount.scene.skills import N_STEPS, SKILLS, skill_id
from jcount.scene.layouts import EMPTY, MAX_BALLS, Layouts
from jcount.scene.postures import BASE

OWN_COLOUR = np.array([0.25, 0.55, 1.0])      # the network's own hand: blue
PUPPET_COLOUR = np.array([1.0, 0.6, 0.1])     # the puppet's: orange


class Episode(NamedTuple):
    """One sequence, per step [15, ...]."""
    seed: int
    skill: str
    columns: np.ndarray       # [11] the layout (row per column, -1 empty)
    frames: np.ndarray        # [15, H, W] the camera image the network saw
    balls: np.ndarray         # [H, W] the ball image (no line, no hands)
    own: np.ndarray           # [15] the own hand drawn (11: none)
    puppet: np.ndarray        # [15] the puppet's hand drawn (11: none)
    said: np.ndarray          # [15] word said (argmax, 0..10)
    word: np.ndarray          # [15] target word
    pointed: np.ndarray       # [15] posture nearest the gesture output (column, 11 base)
    posture: np.ndarray       # [15] target posture
    gesture: np.ndarray       # [15, 7] the gesture output
    gesture_target: np.ndarray  # [15, 7]
    first_wrong: int          # the first step whose word or posture is wrong, or -1


def parse_layout(text: str) -> np.ndarray:
    """``"COL[:ROW],..."`` (columns 0..10, rows 0..4, row 2 if left out) -> [11] int8."""
    columns = np.full(camera.N_COLUMNS, EMPTY, np.int8)
    parts = [p.strip() for p in str(text).split(",") if p.strip()]
    if not parts:
        raise JcountError(f"--layout {text!r}: no balls (give COL[:ROW],...)")
    if len(parts) > MAX_BALLS:
        raise JcountError(f"--layout {text!r}: {len(parts)} balls, at most {MAX_BALLS}")
    for p in parts:
        col, _, row = p.partition(":")
        try:
            c, r = int(col), int(row) if row else 2
        except ValueError:
            raise JcountError(f"--layout {text!r}: {p!r} is not COL[:ROW]") from None
        if not (0 <= c < camera.N_COLUMNS and 0 <= r < camera.N_ROWS):
            raise JcountError(f"--layout {text!r}: {p!r} is outside columns "
                              f"0..{camera.N_COLUMNS - 1}, rows 0..{camera.N_ROWS - 1}")
        if columns[c] != EMPTY:
            raise JcountError(f"--layout {text!r}: two balls in column {c}")
        columns[c] = r
    return columns


def check_request(run: analysis.Run, seed: int, skill: str, layout: str | None,
                  n: int | None, point: int | None) -> None:
    """Before any compile: the episode asked for exists."""
    skill_id(skill)
    if seed not in run.seeds:
        raise JcountError(f"{run.path} has no seed {seed}; its seeds: "
                          f"{run.seeds[0]}..{run.seeds[-1]}" if run.seeds else "none")
    beyond.check_run(run)
    final = run.config.main.iterations
    if point is not None and point != final:
        raise JcountError(f"--point {point}: the parameters of that point were not kept; "
                          f"a run keeps its final network only (--point {final})")
    if layout is not None and n is not None:
        raise JcountError("give --layout or --numerosity, not both")
    if n is not None and not 1 <= n <= MAX_BALLS:
        raise JcountError(f"--numerosity must be in 1..{MAX_BALLS}, got {n}")
    if layout is not None:
        parse_layout(layout)


def episode(run: analysis.Run, seed: int, skill: str = "count_point",
            layout: str | None = None, n: int | None = None,
            point: int | None = None) -> Episode:
    """Seed ``seed``'s final network counting one layout under ``skill``: ``layout``
    ("COL[:ROW],..."; its noise from the seed), else the first layout of ``n`` balls
    (default 5) of its main training's standard test set, the one evaluation scored."""
    check_request(run, seed, skill, layout, n, point)
    cfg = run.config
    rerun = f"{report.rerun_command(run, len(run.seeds))} --out {run.path}-rerun"
    params = beyond.final_networks(run, rerun, seeds=[seed])
    params = jax.tree.map(lambda a: a[0], params)
    if layout is not None:
        cols = jnp.asarray(parse_layout(layout))[None]
        keys = jax.random.key_data(jax.random.key(seed))[None].astype(jnp.uint32)
    else:
        test = beyond.main_test_set(cfg, [seed])
        k = (n or 5) - 1                           # batch 0 holds numerosities 1..10
        cols, keys = test.columns[0, 0, k][None], test.keys[0, 0, k][None]
    scene = render.scene_of(cfg)
    lay = Layouts(cols, keys)
    seqs = learning.sequences(learning.Batch(lay, jnp.asarray([skill_id(skill)], jnp.int32)))
    balls = learning.ball_images(scene, lay)
    tr = beyond.trace_program(cfg.network, True)(params, scene, balls, seqs)
    gesture = network.gesture_output(params["gesture"], tr.hidden4)
    tg = seqs.targets
    frames = jax.vmap(lambda own, pup: render.compose(scene, balls[0], tg.visual[0], own, pup))(
        tr.own[0], tr.puppet[0])
    said, word = np.asarray(tr.said[0]), np.asarray(tg.number[0])
    pointed, posture = np.asarray(tr.pointed[0]), np.asarray(tg.gesture[0])
    points = SKILLS[skill_id(skill)] in ("pointing", "count_point")
    wrong = (said != word) | ((pointed != posture) if points else False)
    return Episode(seed, SKILLS[skill_id(skill)], np.asarray(cols[0]), np.asarray(frames),
                   np.asarray(balls[0]), np.asarray(tr.own[0]), np.asarray(tr.puppet[0]),
                   said, word, pointed, posture, np.asarray(gesture[0]),
                   np.asarray(scene.gestures)[posture],
                   int(np.argmax(wrong)) if wrong.any() else -1)


def coloured(ep: Episode, t: int, scene: render.Scene) -> np.ndarray:
    """Step ``t``'s frame as RGB [H, W, 3]: the image in grey, the own hand tinted blue
    and the puppet's orange where they are drawn."""
    grey = np.repeat(ep.frames[t][..., None], 3, axis=-1)
    hands = np.asarray(scene.hands)
    for hand, colour in ((ep.own[t], OWN_COLOUR), (ep.puppet[t], PUPPET_COLOUR)):
        if hand != BASE:
            a = np.clip(hands[hand] * 1.6, 0, 1)[..., None]
            grey = (1 - a) * grey + a * colour
    return np.clip(grey, 0, 1)


def _where(p: int) -> str:
    return "base" if p == BASE else f"col {p}"


def _frame_axes(ax, ep: Episode, t: int, scene, fontsize=7) -> None:
    ax.imshow(coloured(ep, t, scene), interpolation="nearest", aspect="equal")
    ok_word, ok_point = ep.said[t] == ep.word[t], ep.pointed[t] == ep.posture[t]
    ax.set_title(f"t={t}: said {ep.said[t]} / {ep.word[t]}{'' if ok_word else ' x'}\n"
                 f"points {_where(ep.pointed[t])} / {_where(ep.posture[t])}"
                 f"{'' if ok_point else ' x'}", fontsize=fontsize)
    ax.set_xticks([])
    ax.set_yticks([])
    if t == ep.first_wrong:
        for s in ax.spines.values():
            s.set_color("red")
            s.set_linewidth(3)


def _joints_axes(ax, ep: Episode, upto: int | None = None) -> None:
    steps = np.arange(N_STEPS)
    colours = [f"C{j}" for j in range(ep.gesture.shape[1])]
    for j, c in enumerate(colours):
        ax.plot(steps, ep.gesture[:, j], "-", color=c, lw=1.2, label=f"joint {j}")
        ax.plot(steps, ep.gesture_target[:, j], ":", color=c, lw=1.2)
    if upto is not None:
        ax.axvline(upto, color="black", lw=0.8)
    ax.set(xlabel="step", ylabel="gesture output (solid), target (dotted)", ylim=(-0.05, 1.05),
           title="The gesture output's 7 joints")
    ax.legend(fontsize=6, ncol=2)


def _title(ep: Episode) -> str:
    n = int((ep.columns >= 0).sum())
    verdict = "right" if ep.first_wrong < 0 else f"first wrong at step {ep.first_wrong}"
    return (f"seed {ep.seed}, {ep.skill}, {n} balls in columns "
            f"{np.nonzero(ep.columns >= 0)[0].tolist()}: {verdict} "
            f"(own hand blue, puppet orange; the image at step t shows the hand of "
            f"step t - 1's point)")


def sheet(ep: Episode, scene: render.Scene | None = None):
    """The contact sheet: the 15 frames and the joints panel, as a matplotlib figure."""
    from jcount.findings.plotting import pyplot
    plt = pyplot()
    scene = scene if scene is not None else render.make_scene()
    fig = plt.figure(figsize=(19, 5.2), layout="constrained")
    grid = fig.add_gridspec(3, 7, width_ratios=[1] * 5 + [0.05, 1.6])
    for t in range(N_STEPS):
        _frame_axes(fig.add_subplot(grid[t // 5, t % 5]), ep, t, scene)
    _joints_axes(fig.add_subplot(grid[:, 6]), ep)
    fig.suptitle(_title(ep), fontsize=10)
    return fig


def animation(ep: Episode, scene: render.Scene | None = None):
    """The episode as a matplotlib animation, one frame per step."""
    from matplotlib import animation as anim

    from jcount.findings.plotting import pyplot
    plt = pyplot()
    scene = scene if scene is not None else render.make_scene()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.4), width_ratios=[1.6, 1],
                               layout="constrained")

    def draw(t):
        a.clear()
        b.clear()
        _frame_axes(a, ep, t, scene, fontsize=10)
        _joints_axes(b, ep, upto=t)
        fig.suptitle(_title(ep), fontsize=9)
    return anim.FuncAnimation(fig, draw, frames=N_STEPS, interval=700), fig


def show(run_dir, seed: int | None = None, skill: str = "count_point",
         layout: str | None = None, n: int | None = None, point: int | None = None):
    """For the notebooks: the contact sheet of one episode (``episode``) as a figure."""
    run = analysis.load_run(run_dir)
    ep = episode(run, run.seeds[0] if seed is None else seed, skill, layout, n, point)
    return sheet(ep, render.scene_of(run.config))


def right_and_wrong(run_dir, skill: str, seed: int | None = None):
    """For the notebooks: the sheets of one right and one wrong count of ``skill`` (the
    first of each among the seed's first test batch, 1..10 balls); None where there is
    none, or where the run's final networks are not in the cache (it says which)."""
    run = analysis.load_run(run_dir)
    seed = run.seeds[0] if seed is None else seed
    scene = render.scene_of(run.config)
    found = {}
    try:
        for n in range(1, MAX_BALLS + 1):
            ep = episode(run, seed, skill, n=n)
            found.setdefault(ep.first_wrong < 0, ep)
            if len(found) == 2:
                break
    except JcountError as e:
        print(e)
        return None, None
    return tuple(sheet(found[k], scene) if k in found else None for k in (True, False))


def show_counts(run_dir, seed: int = 0,
                skills=("count_point", "count_nopoint", "puppet")) -> None:
    """For the notebooks: display one right and one wrong count of each of ``skills``
    (``right_and_wrong``), as PNGs (jcount draws on matplotlib's Agg backend, whose
    figures a notebook shows only as text)."""
    import io

    from IPython.display import Image, display

    from jcount.findings.plotting import pyplot
    for skill in skills:
        for fig in right_and_wrong(run_dir, skill, seed=seed):
            if fig is not None:
                buf = io.BytesIO()
                fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
                display(Image(buf.getvalue()))
                pyplot().close(fig)


def write(run_dir, out: str | Path, seed: int | None = None, skill: str = "count_point",
          layout: str | None = None, n: int | None = None,
          point: int | None = None) -> list[Path]:
    """Write the episode's contact sheet (``.png``) or GIF (``.gif``) to ``out``; a path
    without either suffix gets both. Returns the files written."""
    from matplotlib.animation import PillowWriter

    from jcount.findings.plotting import pyplot
    from jcount.io import atomic_path
    out = Path(out)
    if out.suffix not in (".png", ".gif", ""):
        raise JcountError(f"--out {out}: a .png (contact sheet) or .gif (animation)")
    run = analysis.load_run(run_dir)
    seed = run.seeds[0] if seed is None else seed
    check_request(run, seed, skill, layout, n, point)
    ep = episode(run, seed, skill, layout, n, point)
    scene = render.scene_of(run.config)
    targets = [out] if out.suffix else [out.with_suffix(".png"), out.with_suffix(".gif")]
    for path in targets:
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".png":
            fig = sheet(ep, scene)
            with atomic_path(path) as tmp:
                fig.savefig(tmp, format="png", dpi=90)
        else:
            movie, fig = animation(ep, scene)
            with atomic_path(path) as tmp:
                movie.save(str(tmp), writer=PillowWriter(fps=1.5), dpi=80)
        pyplot().close(fig)
    return targets
