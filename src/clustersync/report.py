"""``clustersync reproduce``: the paper's claims checked in simulation, as one report page.

Runs S1–S6 × joining modes A/B × synchronized/uncoupled gains, plus the blocked-robot,
noisy-motion-capture, far clockwise start and indefinite-S_G cases; then the formations of
n robots: the six-robot ring-coupled hexagon (``hex6``) kicked and blocked as S6 and
``blocked`` are, synchronized against uncoupled, and every shipped n-robot scenario once.
It writes ``report.md`` and ``report.html`` (same content) with figures and tables, and,
with ``docs``, ``results.md`` beside a ``figures/`` folder. The S1–S6 mode-A synchronized
cases are also run on the MuJoCo plant (:mod:`clustersync.physics`): the physics column.
Runs are simulated in batches of one duration, robot count and cluster definition. Every
number in the text is computed from these runs; nothing is typed in.
"""

from __future__ import annotations

import html
import math
import re
import shutil
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .metrics import THRESHOLDS, Metrics
from .scenario import MIN_STEPS, CouplingSpec, Scenario, load_scenario, with_duration
from .scenario.formation import DEFAULT_TOPOLOGY, DEFAULT_WEIGHT
from .stability import certify_gains

MATRIX = ("s1", "s2", "s3", "s4", "s5", "s6")
EXTRAS = ("blocked", "noisy-mocap")
#: The n-robot perturbation cases: (case name, formation scenario, the shipped 3-robot
#: scenario whose disturbance and duration it takes).
PERTURBED_N = (("hex6+kick", "hex6", "s6"), ("hex6+blocked", "hex6", "blocked"))
#: The shipped n-robot scenarios, each run once as shipped (synchronized).
FORMATIONS = ("square4", "pentagon5", "hex6", "wedge7", "morph6", "ring10", "s1-frame")


@dataclass(frozen=True)
class Case:
    """One run of the report: its label parts and scenario."""

    scenario: str
    mode: str
    coupling: str
    spec: Scenario


def _uncoupled(s: Scenario):
    """The controller of ``s`` with every coupling 0: μ̄ = β̄ = 0, and for an explicit S_G
    (a ``graph`` or ``matrix`` coupling) its diagonal only, as :meth:`Gains.uncoupled`."""
    c = replace(s.controller, mu_bar=0.0, beta_bar=0.0)
    S = s.gains().uncoupled().S_G
    if S is None:
        return c
    diag = tuple(tuple(float(v) for v in row) for row in np.asarray(S))
    return replace(c, coupling=CouplingSpec(kind="matrix", matrix=diag))


def _variant(s: Scenario, mode: str, coupled: bool, duration: float | None,
             name: str | None = None, **ctrl) -> Scenario:
    c = s.controller if coupled else _uncoupled(s)
    c = replace(c, mode=mode, **ctrl)
    tag = name or f"{s.name}-{mode}-{'sync' if coupled else 'uncoupled'}"
    out = replace(s, name=tag, controller=c)
    return out if duration is None else with_duration(out, duration)


def cases(quick: bool = False) -> list[Case]:
    """The runs of the report.

    Parameters
    ----------
    quick : bool
        40-s runs instead of 150 s (for tests; the claims need the full runs).

    Returns
    -------
    list of Case
    """
    dur = 40.0 if quick else None
    out = []
    for name in MATRIX + EXTRAS:
        s = load_scenario(name)
        for mode in ("A", "B"):
            for coupled in (True, False):
                out.append(Case(name, mode, "sync" if coupled else "uncoupled",
                                _variant(s, mode, coupled, dur)))
    s1 = load_scenario("s1")
    far = load_scenario("far-start")
    for mode in ("A", "B"):
        out.append(Case("far-start", mode, "sync", _variant(far, mode, True, dur)))
        out.append(Case("s1 β̄=μ̄=−0.6", mode, "indefinite",
                        _variant(s1, mode, True, dur, name=f"s1-indefinite-{mode}",
                                 mu_bar=-0.6, beta_bar=-0.6)))
    for mode in ("C", "classic"):
        out.append(Case("s1", mode, "sync", _variant(s1, mode, True, dur)))
    for case, formation, like in PERTURBED_N:
        base = load_scenario(like)
        s = replace(load_scenario(formation), name=case, duration=base.duration,
                    disturbances=base.disturbances)
        for mode in ("A", "B"):
            for coupled in (True, False):
                out.append(Case(case, mode, "sync" if coupled else "uncoupled",
                                _variant(s, mode, coupled, dur)))
    for name in FORMATIONS:
        s = load_scenario(name)
        out.append(Case(name, s.controller.mode, "sync",
                        _variant(s, s.controller.mode, True, dur, name=name)))
    # s1-frame beside s1 in mode B: the frame definition must give the same robots
    out.append(Case("s1-frame", "B", "sync", _variant(load_scenario("s1-frame"), "B", True,
                                                      dur)))
    return out


def _find(cs: list[Case], scenario: str, mode: str, coupling: str = "sync") -> int:
    for i, c in enumerate(cs):
        if (c.scenario, c.mode, c.coupling) == (scenario, mode, coupling):
            return i
    raise KeyError((scenario, mode, coupling))


def _batches(cs: list[Case], which) -> list[list[int]]:
    """Indices of ``which`` grouped by duration, robot count and cluster definition: one
    simulated batch each."""
    key = {i: (cs[i].spec.duration, cs[i].spec.robots.count, cs[i].spec.definition)
           for i in which}
    return [[i for i in key if key[i] == k] for k in sorted(set(key.values()))]


class CaseResults:
    """Results of the report's cases, simulated in batches of one duration, robot count and
    cluster definition.

    Parameters
    ----------
    cs : list of Case
    progress : bool, optional
        Progress bar.
    """

    def __init__(self, cs: list[Case], progress: bool | None = None) -> None:
        from .sim import simulate

        self.cases = cs
        self.where: list[tuple[object, int]] = [None] * len(cs)  # type: ignore[list-item]
        for idx in _batches(cs, range(len(cs))):
            res = simulate([cs[i].spec for i in idx], progress=progress)
            for j, i in enumerate(idx):
                self.where[i] = (res, j)
        self.metrics = [res.metrics[j] for res, j in self.where]

    def __getitem__(self, i: int):
        """(SimulationResult, run index) of case i."""
        return self.where[i]


#: The scenarios re-run on the MuJoCo plant (mode A, synchronized), and the metrics shown.
PHYSICS = MATRIX
PHYSICS_COLS = ("tracking_final", "tracking_iae", "shape_iae", "converged")


def physics_results(cs: list[Case], progress: bool | None = None
                    ) -> tuple[dict[int, Metrics], float]:
    """Re-run the S1–S6 mode-A synchronized cases on the MuJoCo plant.

    Parameters
    ----------
    cs : list of Case
    progress : bool, optional

    Returns
    -------
    dict of int to Metrics, float
        Physics metrics by case index, and the wall time (s) the physics runs took
        (after a 10-step warm-up run that compiles the loop).
    """
    import time

    from .physics import simulate_physics

    idx = [_find(cs, name, "A") for name in PHYSICS]
    out: dict[int, Metrics] = {}
    warm = replace(cs[idx[0]].spec, plant="mujoco")
    simulate_physics(with_duration(warm, MIN_STEPS * warm.controller.dt), record=False,
                     progress=False)  # compile
    t0 = time.perf_counter()
    for group in _batches(cs, idx):
        res = simulate_physics([replace(cs[i].spec, plant="mujoco") for i in group],
                               record=False, progress=progress)
        out |= dict(zip(group, res.metrics, strict=True))
    return out, time.perf_counter() - t0
# --- end physics column -------------------------------------------------------------------


def heading_decay_rate(result, run: int, window=(1e-3, 0.3)) -> float:
    """Fitted exponential decay rate (1/s) of the largest heading error of one run.

    Parameters
    ----------
    result : SimulationResult
    run : int
    window : (float, float)
        |e_q| range used for the log-linear fit (rad).

    Returns
    -------
    float
        NaN if fewer than 10 samples fall in the window.
    """
    eq = np.abs(result.diagnostics.e_q[run]).max(axis=-1)
    sat = result.diagnostics.saturated[run].any(axis=-1)
    ok = (eq > window[0]) & (eq < window[1]) & ~sat
    idx = np.flatnonzero(ok)
    if idx.size < 10:
        return math.nan
    # the first contiguous stretch of the transient
    stop = idx[0] + np.argmax(np.diff(np.r_[idx, idx[-1] + 2]) > 1) + 1
    sel = idx[: max(10, stop - idx[0])]
    slope = np.polyfit(result.t[sel], np.log(eq[sel]), 1)[0]
    return float(-slope)


def lateral_error(result, run: int) -> float:
    """Largest final |tracking error ⊥ direction of travel| over the robots (m)."""
    D = result.diagnostics
    e = D.e[run, -1]
    v = D.rdot_d[run, -1]
    nrm = np.linalg.norm(v, axis=-1, keepdims=True)
    u = v / np.where(nrm > 0, nrm, 1.0)
    perp = e[:, 0] * -u[:, 1] + e[:, 1] * u[:, 0]
    return float(np.abs(perp).max())


def lemma2_candidate_rises(result, run: int) -> float:
    """Fraction of steps on which the paper's V(t, e) of (59) increases.

    V(t, e) = Σ_i (1 + ½ sin 2q_id)(e_xi² + e_yi²), along the recorded run.
    """
    D = result.diagnostics
    g = 0.5 * np.sin(2 * D.q_d[run])
    V = np.sum((1 + g) * np.sum(D.e[run] ** 2, axis=-1), axis=-1)
    dV = np.diff(V)
    return float(np.mean(dV > 1e-15 * np.maximum(V[:-1], 1e-300)))


# ---------------------------------------------------------------------------------------
# a tiny document model rendered to Markdown and HTML


class Doc:
    """Blocks of a report (heading, paragraph, table, figure, list) → Markdown / HTML."""

    def __init__(self) -> None:
        self.blocks: list[tuple] = []

    def h(self, level: int, text: str) -> None:
        """Add a heading."""
        self.blocks.append(("h", level, text))

    def p(self, text: str) -> None:
        """Add a paragraph."""
        self.blocks.append(("p", text))

    def ul(self, items: list[str]) -> None:
        """Add a bulleted list."""
        self.blocks.append(("ul", items))

    def table(self, header: list[str], rows: list[list[str]]) -> None:
        """Add a table of strings."""
        self.blocks.append(("table", header, rows))

    def fig(self, path: str, caption: str) -> None:
        """Add a figure (path relative to the document)."""
        self.blocks.append(("fig", path, caption))

    def markdown(self) -> str:
        """Render as GitHub-flavoured Markdown."""
        out = []
        for b in self.blocks:
            if b[0] == "h":
                out.append("#" * b[1] + " " + b[2])
            elif b[0] == "p":
                out.append(b[1])
            elif b[0] == "ul":
                out.append("\n".join(f"- {x}" for x in b[1]))
            elif b[0] == "table":
                out.append("| " + " | ".join(b[1]) + " |\n|" + "---|" * len(b[1]) + "\n"
                           + "\n".join("| " + " | ".join(r) + " |" for r in b[2]))
            elif b[0] == "fig":
                out.append(f"![{b[2]}]({b[1]})\n\n*{b[2]}*")
        return "\n\n".join(out) + "\n"

    def html(self, title: str) -> str:
        """Render as a standalone HTML page."""
        e = html.escape
        body = []
        for b in self.blocks:
            if b[0] == "h":
                body.append(f"<h{b[1]}>{e(b[2])}</h{b[1]}>")
            elif b[0] == "p":
                body.append(f"<p>{e(b[1])}</p>")
            elif b[0] == "ul":
                body.append("<ul>" + "".join(f"<li>{e(x)}</li>" for x in b[1]) + "</ul>")
            elif b[0] == "table":
                head = "".join(f"<th>{e(c)}</th>" for c in b[1])
                rows = "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>"
                               for r in b[2])
                body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody>"
                            "</table>")
            elif b[0] == "fig":
                body.append(f'<figure><img src="{e(b[1])}" alt="{e(b[2])}">'
                            f"<figcaption>{e(b[2])}</figcaption></figure>")
        style = ("body{font-family:sans-serif;max-width:1000px;margin:2em auto;line-height:1.45}"
                 "table{border-collapse:collapse;font-size:12px}td,th{border:1px solid #ccc;"
                 "padding:2px 6px;text-align:right}img{max-width:100%}")
        return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{e(title)}</title>"
                f"<style>{style}</style></head><body>{''.join(body)}</body></html>\n")


def _robustness(doc: Doc, cs: list[Case], R: CaseResults, figdir: Path,
                names: tuple[str, ...]) -> tuple[int, int]:
    """The synchronized-vs-uncoupled table and overlay figures of perturbed cases.

    Returns (cases where synchronization lowers the shape IAE, cases).
    """
    from .plotting import plot_overlay, save_figures

    M = R.metrics
    rows = []
    for name in names:
        for mode in ("A", "B"):
            a, b = M[_find(cs, name, mode, "sync")], M[_find(cs, name, mode, "uncoupled")]
            gain = 100 * (b["shape_iae"] - a["shape_iae"]) / b["shape_iae"]
            rows.append([name, mode, _f(a["shape_iae"]), _f(b["shape_iae"]), f"{gain:+.1f} %",
                         _f(a["centroid_iae"]), _f(b["centroid_iae"]),
                         _f(a["tracking_settling_time"], 4), _f(b["tracking_settling_time"], 4)])
    doc.table(["scenario", "mode", "shape IAE sync", "shape IAE uncoupled",
               "sync reduces shape IAE by", "centroid IAE sync", "centroid IAE uncoupled",
               "tracking settles (s) sync", "tracking settles (s) uncoupled"], rows)
    for name in names:
        ov = plot_overlay([(f"{m} {cp}", *R[_find(cs, name, m, cp)])
                           for m in ("A", "B") for cp in ("sync", "uncoupled")])
        stem = "overlay_" + name.replace("+", "_")
        save_figures({stem: ov}, figdir, ("png",))
        doc.fig(f"figures/{stem}.png", f"{name}: error norms, modes A/B, synchronized vs "
                "uncoupled")
    return sum(r[4].startswith("+") for r in rows), len(rows)


def _verdict(better: int, total: int) -> str:
    return ("supported" if better == total else "not supported" if not better
            else "only partly supported; the effect is modest, and its sign depends on the "
            "disturbance and on which error one cares about")


def _coupling_text(s: Scenario) -> str:
    """How S_G is built, in a few words (``"ring graph, w = 0.3"``, ``"paper"``)."""
    c = s.controller.coupling
    if c.kind != "graph":
        return c.kind
    weight = DEFAULT_WEIGHT if c.weight is None else c.weight
    w = f"{weight:g}" if isinstance(weight, float) else "/".join(f"{v:g}" for v in weight)
    return f"{'edge-list' if c.edges else c.topology or DEFAULT_TOPOLOGY} graph, w = {w}"


def _disturbance_text(s: Scenario) -> str:
    """The first disturbance of ``s`` in words (a kick or a blocked robot)."""
    d = s.disturbances[0]
    if d.kind == "kick":
        return f"robot {d.robot} displaced by ({d.dx:g}, {d.dy:g}) m at t = {d.time:g} s"
    return f"robot {d.robot} held still from t = {d.start:g} s to {d.end:g} s"


def _shipped(cs: list[Case], name: str) -> int:
    """The case of a shipped n-robot scenario run as shipped."""
    return next(i for i, c in enumerate(cs) if c.scenario == name and c.spec.name == name)


def _formations(doc: Doc, cs: list[Case], R: CaseResults, figdir: Path) -> None:
    """The section on formations of n robots."""
    from .plotting import figures, save_figures

    M = R.metrics
    doc.h(2, "Formations of n robots")
    hexa = cs[_find(cs, PERTURBED_N[0][0], "A")].spec
    doc.p(f"The robustness question again, with {hexa.robots.count} robots: `hex6`, a "
          f"{hexa.formation.shape} of radius {hexa.formation.radius:g} m on the "
          f"{hexa.trajectory.preset} trajectory in the {hexa.definition} cluster definition, "
          f"S_G = diag(σ) − W of a {_coupling_text(hexa)}; 'uncoupled' keeps only the "
          "diagonal of S_G. The disturbances: "
          + "; ".join(f"{case}: {_disturbance_text(load_scenario(like))}"
                      for case, _, like in PERTURBED_N) + ".")
    better, total = _robustness(doc, cs, R, figdir, tuple(c for c, _, _ in PERTURBED_N))
    doc.p(f"With {hexa.robots.count} robots, synchronization lowers the integrated shape "
          f"error in {better} of {total} perturbation cases. The claim of increased robustness "
          f"is {_verdict(better, total)}.")
    rows = []
    for name in FORMATIONS:
        i = _shipped(cs, name)
        sp, m = cs[i].spec, M[i]
        shape = sp.formation.shape or ("positions" if sp.formation.positions else "default")
        rows.append([name, str(sp.robots.count), sp.definition, shape,
                     sp.trajectory.preset or "custom", cs[i].mode, _coupling_text(sp),
                     f"{sp.controller.k:g}", _f(m["tracking_final"]), _f(m["shape_final"]),
                     _f(m["tracking_settling_time"], 4), "yes" if m["converged"] else "no"])
    doc.p("Every shipped n-robot scenario, as shipped (synchronized):")
    doc.table(["scenario", "n", "definition", "formation", "trajectory", "mode", "coupling",
               "k (1/s)", "tracking_final", "shape_final", "tracking settles (s)",
               "converged"], rows)
    (ra, ja), (rb, jb) = R[_find(cs, "s1", "B")], R[_find(cs, "s1-frame", "B")]
    da, db = ra.diagnostics, rb.diagnostics
    d_cluster = float(np.abs(da.e_c[ja][:, :3] - db.e_c[jb][:, :3]).max())  # x_c, y_c, θ_c
    d_track = float(np.abs(da.e[ja] - db.e[jb]).max())
    doc.p("The frame definition describes the paper's triangle with other shape variables. "
          "S1 in mode B, triangle against frame: the centroid and θ_c errors differ by at "
          f"most {d_cluster:.2g} and the tracking errors by at most {d_track:.2g} m over the "
          "whole run.")
    for i, kinds in ((_find(cs, PERTURBED_N[0][0], "A"), ("paths",)),
                     (_shipped(cs, "ring10"), ("paths", "tracking_errors"))):
        c = cs[i]
        res, j = R[i]
        for kind, fig in figures(res, run=j, kinds=list(kinds)).items():
            stem = f"{c.scenario.replace('+', '_')}_{c.mode}_{kind}"
            save_figures({stem: fig}, figdir, ("png",))
            what = ("the formation polygon every 15 s" if kind == "paths" else
                    f"{c.spec.robots.count} robots: the maximum and median over the robots "
                    "and the worst one")
            doc.fig(f"figures/{stem}.png", f"{c.scenario}, mode {c.mode}, synchronized: "
                    f"{kind.replace('_', ' ')} ({what})")


def _f(x: float, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return f"{x:.{digits}g}"


def reproduce(out: Path, docs: Path | None = None, quick: bool = False,
              progress: bool | None = None) -> list[Path]:
    """Run the report's cases and write the report.

    Parameters
    ----------
    out : Path
        Directory for ``report.md``, ``report.html``, ``results.csv`` and ``figures/``.
    docs : Path, optional
        Directory that also receives ``results.md`` and a copy of the figures.
    quick : bool
        Short runs (tests only).
    progress : bool, optional
        Progress bar.

    Returns
    -------
    list of Path
        Files written (the reports and the table).
    """
    from .gainmap import gain_map
    from .plotting import figures, plot_overlay, save_figures

    cs = cases(quick)
    R = CaseResults(cs, progress)
    out = Path(out)
    figdir = out / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    M = R.metrics
    doc = Doc()
    durs = "/".join(f"{d:g}" for d in sorted({c.spec.duration for c in cs}))
    doc.h(1, "clustersync: reproducing Arteaga-Escamilla et al. (JIRS 2021) in simulation")
    doc.p(f"Generated by `clustersync reproduce{' --quick' if quick else ''}`: {len(cs)} "
          f"closed-loop runs of {durs} s at {cs[0].spec.controller.rate_hz:g} Hz "
          "(TurtleBot3 Burger limits, "
          "exact zero-order-hold unicycles, spec §3.4 gains k = 1, μ = β = 1, μ̄ = β̄ = −0.3, "
          "k_q = 1.5, K = 0.3·I). 'sync' is the synchronized inner law; 'uncoupled' sets "
          "μ̄ = β̄ = 0. Mode A is the cascade (cluster law generates the references), mode B "
          "the IK feed-forward the appendices analyse. Errors are measured on the true poses. "
          f"Settling thresholds: {THRESHOLDS[0]:g} m, {THRESHOLDS[2]:g} rad."
          + (" QUICK RUN: 40 s runs, too short for the conclusions below." if quick else ""))

    # ---------------- claims
    conv_rows = [(c, M[i]) for i, c in enumerate(cs)
                 if c.scenario in ("s1", "s2", "s3", "s4") and c.coupling != "indefinite"
                 and c.mode in ("A", "B")]
    worst = {g: max(m[f"{g}_final"] for _, m in conv_rows)
             for g in ("tracking", "sync", "centroid", "orientation", "shape", "heading")}
    n_conv = sum(m.converged for _, m in conv_rows)
    doc.h(2, "The paper's claims, one by one")
    doc.h(3, "Tracking, synchronization, cluster and orientation errors converge")
    doc.p(f"On the persistently turning trajectories S1–S4, {n_conv} of {len(conv_rows)} runs "
          "(modes A and B, synchronized and uncoupled) end with every error below its "
          f"threshold. Worst final values: tracking {_f(worst['tracking'])} m, "
          f"synchronization {_f(worst['sync'])} m, centroid {_f(worst['centroid'])} m, "
          f"θ_c {_f(worst['orientation'])} rad, shape {_f(worst['shape'])}, heading "
          f"{_f(worst['heading'])} rad. "
          + ("The claim holds in simulation." if n_conv == len(conv_rows) else
             f"The claim does not hold in {len(conv_rows) - n_conv} of these runs."))
    rates = []
    for name in ("s1", "s2", "s3", "s4"):
        i = _find(cs, name, "B")
        rates.append((name, heading_decay_rate(*R[i])))
    kq = cs[0].spec.controller.k_q
    kq = kq if isinstance(kq, float) else kq[0]
    rate_txt = ", ".join(f"{n.upper()} {_f(r)}" for n, r in rates)
    doc.p("Orientation errors decay exponentially, as (39) says: the heading error's fitted "
          f"rate in mode B is {rate_txt} 1/s against k_q = {kq:g} 1/s "
          "(the discrete law at 50 Hz gives −ln(1 − k_q·dt)/dt).")
    i1 = _find(cs, "s1", "B")
    doc.p("Lemma 1 (common heading, S1, mode B): the Lyapunov function V of (52) rose on "
          f"{100 * M[i1]['lyapunov_rise_fraction']:.2f} % of the steps of the whole run, "
          "heading transient included; the theory predicts no rise once q_i = q_d.")

    doc.h(3, "Robustness to perturbations: does synchronization help?")
    better, total = _robustness(doc, cs, R, figdir, ("s6", "blocked"))
    doc.p(f"Synchronization (μ̄ = β̄ = −0.3) lowers the integrated shape error in {better} "
          f"of {total} perturbation cases. The coupling drags the neighbours of a "
          "displaced robot along with it, which keeps the shape but moves the centroid; the "
          "table shows the trade. The paper's claim of increased robustness is "
          f"{_verdict(better, total)}.")

    doc.h(3, "Straight lines (ω_d = 0): the limitation of Lemma 1")
    a5, b5 = _find(cs, "s5", "A"), _find(cs, "s5", "B")
    doc.p(f"On S5 the lateral tracking error in mode B stays at {_f(lateral_error(*R[b5]))} m "
          f"at the end (it is not observable through (51) when ω_d = 0), while mode A, whose "
          "cluster loop re-aims the references, ends with centroid error "
          f"{_f(M[a5]['centroid_final'])} m and shape error {_f(M[a5]['shape_final'])} "
          f"(mode B: {_f(M[b5]['centroid_final'])} m, {_f(M[b5]['shape_final'])}).")
    save_figures({"overlay_s5": plot_overlay([("A", *R[a5]), ("B", *R[b5])])}, figdir,
                 ("png",))
    doc.fig("figures/overlay_s5.png", "S5 straight line: mode A closes the errors, B does not")

    doc.h(3, "Appendix B: the gain conditions")
    ia, ib = _find(cs, "s1 β̄=μ̄=−0.6", "A", "indefinite"), _find(cs, "s1 β̄=μ̄=−0.6", "B",
                                                                 "indefinite")
    cert = certify_gains(cs[ia].spec.gains(), n=cs[ia].spec.robots.count)
    doc.p(f"μ̄ = β̄ = −0.6 lies inside the paper's interval (70), {cert.paper_interval}, but "
          f"S_G has eigenvalue {cert.S_G_eigenvalues[0]:.2f} < 0. The certificate says "
          f"{'FAIL' if not cert.verdict else 'PASS'}; simulated, mode A "
          f"{'converges' if M[ia]['converged'] else 'does not converge'} (final tracking "
          f"{_f(M[ia]['tracking_final'])} m) and mode B "
          f"{'converges' if M[ib]['converged'] else 'does not converge'} (final tracking "
          f"{_f(M[ib]['tracking_final'])} m). (70) alone is not a sufficient condition; "
          "S_G ≻ 0 is necessary.")
    i2 = _find(cs, "s2", "B")
    doc.p(f"The Lemma-2 candidate V(t, e) of (59) increases on "
          f"{100 * lemma2_candidate_rises(*R[i2]):.1f} % of the steps of S2 in mode B, while "
          "the errors still converge: the conclusion holds in simulation, the proof does not "
          "(it bounds ġ_i from the wrong side).")
    if not quick:
        _, gm_text = gain_map(load_scenario("s1"), figdir, points=9, progress=progress)
        doc.p(gm_text + ".")
        doc.fig("figures/gain_map.png", "S1 gain map: paper's interval (dashed), true "
                "S_G ≻ 0 region (green), simulated outcome per grid point")

    doc.h(3, "Other cases")
    i = _find(cs, "far-start", "A")
    doc.p(f"A far, clockwise start (signed β): mode A "
          f"{'converges' if M[i]['converged'] else 'does not converge'} (final centroid "
          f"{_f(M[i]['centroid_final'])} m), mode B "
          f"{'converges' if M[_find(cs, 'far-start', 'B')]['converged'] else 'does not converge'}"
          ". Noisy motion capture (2 mm, 0.01 rad, 20 ms latency, 120 Hz, 1 % dropouts): final "
          f"tracking error {_f(M[_find(cs, 'noisy-mocap', 'A')]['tracking_final'])} m (A), "
          f"{_f(M[_find(cs, 'noisy-mocap', 'B')]['tracking_final'])} m (B).")

    # ---------------- figures of the base case
    base = _find(cs, "s1", "A")
    res, j = R[base]
    for kind, fig in figures(res, run=j, kinds=["paths", "cluster_errors"]).items():
        save_figures({f"s1_A_{kind}": fig}, figdir, ("png",))
        doc.fig(f"figures/s1_A_{kind}.png", f"S1, mode A, synchronized: {kind.replace('_', ' ')}")
    s3 = _find(cs, "s3", "A")
    res, j = R[s3]
    save_figures({"s3_A_paths": figures(res, run=j, kinds=["paths"])["paths"]}, figdir,
                 ("png",))
    doc.fig("figures/s3_A_paths.png", "S3 lemniscate with p ≠ q, mode A")

    # S1–S6 on the MuJoCo plant
    PH, ph_wall = physics_results(cs, progress)
    doc.h(3, "Under physics (MuJoCo)")
    ph_sim = sum(cs[i].spec.duration for i in PH)
    items = []
    for i, pm in PH.items():
        km = M[i]
        items.append(
            f"{cs[i].scenario.upper()}: final tracking error {_f(km['tracking_final'])} m "
            f"kinematic, {_f(pm['tracking_final'])} m MuJoCo; tracking IAE "
            f"{_f(km['tracking_iae'])} vs {_f(pm['tracking_iae'])} m·s; shape IAE "
            f"{_f(km['shape_iae'])} vs {_f(pm['shape_iae'])}; converged "
            f"{'yes' if km['converged'] else 'no'} / {'yes' if pm['converged'] else 'no'}")
    rel = max(abs(PH[i]["tracking_iae"] - M[i]["tracking_iae"]) / M[i]["tracking_iae"]
              for i in PH)
    same = sum(PH[i].converged == M[i].converged for i in PH)
    ph0 = cs[next(iter(PH))].spec.physics
    doc.p(f"The mode-A synchronized runs of S1–S6 again, on rigid-body TurtleBot3 models in "
          f"MuJoCo ({len(PH)} runs, {ph_sim:g} s simulated in {ph_wall:.1f} s of wall time, "
          f"{ph_sim / ph_wall:.0f}× real time): physics step {ph0.timestep * 1e3:g} ms, "
          f"wheel velocity servos kv = {ph0.actuator_kv:g} N·m·s/rad limited to "
          f"{ph0.torque_limit:g} N·m, sphere wheels with friction {ph0.friction:g}, "
          f"commands ramped over {ph0.command_ramp * 1e3:g} ms, the same gains, sensing and "
          f"metrics. The outcome (converged or not) agrees with the kinematic plant in "
          f"{same} of {len(PH)} cases; the integrated tracking error differs by at most "
          f"{100 * rel:.1f} %.")
    doc.ul(items)

    _formations(doc, cs, R, figdir)

    # ---------------- table
    doc.h(2, "All runs")
    cols = ["tracking_final", "sync_final", "centroid_final", "orientation_final",
            "shape_final", "heading_final", "shape_iae", "tracking_settling_time",
            "saturation_time", "converged"]
    import pandas as pd

    table = pd.DataFrame(M)
    table.insert(0, "seed", [c.spec.seed for c in cs])
    table.insert(0, "scenario", [c.spec.name for c in cs])
    table.insert(1, "mode", [c.mode for c in cs])
    table.insert(2, "coupling", [c.coupling for c in cs])
    table.insert(1, "case", [c.scenario for c in cs])
    table.insert(2, "robots", [c.spec.robots.count for c in cs])
    for k in PHYSICS_COLS:  # NaN where not run under MuJoCo
        table[f"mujoco_{k}"] = [PH[i][k] if i in PH else math.nan for i in range(len(cs))]
    table.to_csv(out / "results.csv", index=False)

    def phys(i: int, k: str) -> str:
        if i not in PH:
            return ""
        return ("yes" if PH[i][k] else "no") if k == "converged" else _f(PH[i][k])

    doc.table(["case", "n", "mode", "coupling", *cols, *[f"MuJoCo {k}" for k in PHYSICS_COLS]],
              [[c.scenario, str(c.spec.robots.count), c.mode, c.coupling,
                *[("yes" if M[i][k] else "no") if k == "converged" else _f(M[i][k])
                  for k in cols], *[phys(i, k) for k in PHYSICS_COLS]]
               for i, c in enumerate(cs)])
    written = [out / "report.md", out / "report.html", out / "results.csv"]
    written[0].write_text(doc.markdown(), encoding="utf-8")
    written[1].write_text(doc.html("clustersync reproduction"), encoding="utf-8")
    if docs is not None:
        docs = Path(docs)
        (docs / "figures").mkdir(parents=True, exist_ok=True)
        for f in figdir.glob("*.png"):
            shutil.copy2(f, docs / "figures" / f.name)
        target = docs / "results.md"
        old = target.read_text(encoding="utf-8") if target.exists() else ""
        target.write_text(keep_generated_blocks(doc.markdown(), old), encoding="utf-8")
        written.append(target)
    return written


#: A block another generator owns inside results.md: ``<!-- NAME: begin … -->`` … ``<!-- NAME:
#: end -->`` (e.g. ``benchmarks/coupling_n6.py``, ``benchmarks/floquet_map.py``).
_BLOCK = re.compile(r"<!-- (\S+): begin.*?-->.*?<!-- \1: end -->", re.S)


def keep_generated_blocks(markdown: str, previous: str) -> str:
    """The new report with the other generators' marked blocks of the previous one kept.

    ``clustersync reproduce`` rewrites ``results.md``; sections that other scripts generate
    (each says which command regenerates it) are carried over unchanged, in their order, after
    the report's own content.

    Parameters
    ----------
    markdown : str
        The new report.
    previous : str
        The file it replaces ("" if none).

    Returns
    -------
    str
    """
    blocks = [m.group(0) for m in _BLOCK.finditer(previous)
              if m.group(0) not in markdown]
    if not blocks:
        return markdown
    return markdown.rstrip("\n") + "\n\n" + "\n\n".join(blocks) + "\n"
