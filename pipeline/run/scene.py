"""What a Rerun recording of a case shows: the model in 3-D, the paper's top view, the SCA
iterates, the flight of the final plan with its links, and a verification's delivered data.

Logged to a :class:`rerun.RecordingStream` that already has its sink (:mod:`pipeline.run.live`
gives it one).  Coordinates are the model's [m], unchanged: x, y as in the scenario, z the
height (UAV at ``H_A``, IRSs at ``H_I``, UEs at ``H_U``, Sec. II of the paper).

Entities.  Timeline ``sca_iteration`` = the SCA iteration; ``flight_time`` [s] and
``flight_segment`` (n) = the flight of the final plan; static entities carry no time.

* ``world``: the 3-D view, right-handed with z up (``rr.ViewCoordinates.RIGHT_HAND_Z_UP``).
  Static: ``world/ue`` (UEs at H_U), ``world/irs`` (each IRS a small square panel at H_I,
  ``world/irs_mast`` its mast down to H_U), ``world/endpoints`` (q_0, q_F at H_A).
  ``world/trajectory``: the trajectory at H_A, one strip per segment, coloured by
  :func:`scheduled_ue` (the UE with the largest served share, grey: nobody has
  :data:`MIN_SHARE`); on ``sca_iteration`` each iterate, on the flight timelines the final
  plan.  On the flight timelines only: ``world/uav`` (the UAV at q[n], H_A, for the T_n of
  segment n: the model evaluates segment n's rate there, eq. (19)), ``world/links/direct``
  and ``world/links/irs`` (UAV-IRS w-UE k), the links of :func:`segment_links`, each as
  thick as its time share (a full share: :func:`link_radius`; at least :data:`LINK_FLOOR`
  of it).
* ``top``: the 2-D top view (Figs. 3-6 of the paper), with x right and y up: ``top`` carries a
  static transform that mirrors y (Rerun's 2-D views draw y downwards), so the entities under
  it keep the model's coordinates; the view is rooted at ``/`` (a view ignores the transform
  of its own origin).  ``top/ue``, ``top/irs``, ``top/endpoints`` (static),
  ``top/trajectory`` (one strip) and ``top/scheduled`` (one strip per segment, coloured as
  above) on both timelines, ``top/uav`` on the flight timelines.
* ``profile/speed`` bar chart of V_n = |q[n+1] - q[n]| / T_n [m/s] against n;
  ``profile/tau/ue<k>`` tau_n,k [s]; ``profile/eta/ue<k>`` the sum over IRSs of eta_n,w,k [s]
  and ``profile/eta_full`` the tensor eta [N x W x K] [s] (the techniques with eta: matching,
  Algorithm 2 and its optimised variant) (``sca_iteration``).
* ``metrics/energy``, ``metrics/objective`` [J], ``metrics/flight_time`` [s], ``metrics/N``
  (path segments of the iterate [-]: ceil(N / c) in the coarse phase of
  ``solver.coarse_to_fine = c``,
  back to N at the ``resampled`` iterate, up at each refinement of the "converged"
  discretization, on the same timeline, which runs on across all of them).
* ``solver/status`` text log per iteration (INFO for Clarabel's Solved/AlmostSolved, the
  initial point and a closed form, WARN for a status that stops the SCA) and the final result
  (its outcome, :mod:`pipeline.study.outcomes`: INFO converged, WARN not converged, ERROR
  solver stopped or infeasible).
* ``flight/speed`` V_n [m/s] and ``flight/share/ue<k>`` the served share of T_n [-]
  (:func:`served_share`) along the flight; ``flight/status`` the plan's outcome, then one
  line per segment (who is served, through which IRSs).

A verification archive (:mod:`pipeline.run.verify`) adds, besides the static scene and, when
the plan's archive lies beside it and is the one verified, the plan's flight:
``verify/delivered/ue<k>`` the data delivered in flight m [Mbit] against ``verify/Q/ue<k>``
(timeline ``verify_flight`` = m), ``verify/p_met`` the bar chart of P(Q met) per UE [-], and
``verify/summary`` a table of the per-UE statistics.
"""

from __future__ import annotations

import warnings

import numpy as np

from pipeline.model.power import speeds
from pipeline.model.rate import carrier_technique
from pipeline.study.outcomes import iterate_level, judge_result
from pipeline.study.stage import Iterate, Result

APP_ID = "irs_uav_pipeline"
TIMELINE = "sca_iteration"
#: the flight of the final plan: the time along the flight [s] and the segment n
FLIGHT_TIME = "flight_time"
FLIGHT_SEGMENT = "flight_segment"
#: the flights of a verification, m = 0 .. F-1
VERIFY_FLIGHT = "verify_flight"
#: a link is drawn for segment n when its time share tau_n,k / T_n (eta_n,w,k / T_n) is at
#: least this [-]: an interior-point solution leaves shares of ~1e-9 where nobody is served
MIN_SHARE = 0.01
#: the thinnest link drawn, as a fraction of a full-share link's radius (so that a 1 % share
#: stays visible: shares from 1 % to 10 % are drawn alike) [-]
LINK_FLOOR = 0.1

# UE colours (RGB; matplotlib's tab10, then the darker and lighter halves of tab20b/tab20c:
# 20 distinct colours, repeating beyond), then IRS / endpoint / idle / UAV colours
_UE_COLORS = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (188, 189, 34),
    (23, 190, 207),
    (57, 59, 121),
    (99, 121, 57),
    (140, 109, 49),
    (132, 60, 57),
    (123, 65, 115),
    (49, 130, 189),
    (230, 85, 13),
    (49, 163, 84),
    (117, 107, 177),
    (82, 82, 82),
    (158, 202, 225),
]
_IRS_COLOR = (120, 120, 120)
_END_COLOR = (0, 0, 0)
_IDLE_COLOR = (190, 190, 190)
_UAV_COLOR = (20, 20, 20)


def ue_color(k: int) -> tuple:
    """The RGB colour of UE k (0-based), the same in every view."""
    return _UE_COLORS[k % len(_UE_COLORS)]


def blueprint():
    """Default layout: 3-D view over the top view | energy, objective, N, solver log, the
    flight log | speed, tau, eta per segment, the flight's speed and time shares.  The time
    panel opens on ``sca_iteration``; choose ``flight_time`` there to fly the final plan."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            _scene_column(),
            rrb.Vertical(
                rrb.TimeSeriesView(name="energy E_tot [J]", origin="metrics/energy"),
                rrb.TimeSeriesView(name="objective [J]", origin="metrics/objective"),
                rrb.Tabs(
                    rrb.TimeSeriesView(name="segments N", origin="metrics/N"),
                    rrb.TimeSeriesView(name="flight time [s]", origin="metrics/flight_time"),
                ),
                rrb.TextLogView(name="solver", origin="solver"),
                rrb.TextLogView(name="flight: links of segment n", origin="flight/status"),
            ),
            rrb.Vertical(
                rrb.BarChartView(name="speed V_n [m/s]", origin="profile/speed"),
                rrb.BarChartView(name="tau_n,k [s]", origin="profile/tau"),
                rrb.BarChartView(name="eta_n,k (sum over IRSs) [s]", origin="profile/eta"),
                rrb.TimeSeriesView(name="flight: speed V_n [m/s]", origin="flight/speed"),
                rrb.TimeSeriesView(
                    name="flight: time share tau_n,k / T_n [-]", origin="flight/share"
                ),
            ),
            column_shares=[2, 1, 1],
        ),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def _scene_column():
    """The 3-D view over the top view.  The top view is rooted at ``/`` so that the
    transform of ``top`` (mirroring y) applies (a view's own origin is its frame, whose
    transform it ignores), with ``top/**`` only."""
    import rerun.blueprint as rrb

    return rrb.Vertical(
        rrb.Spatial3DView(name="model, z up [m]", origin="world"),
        rrb.Spatial2DView(name="top view, x right, y up [m]", origin="/", contents=["+ top/**"]),
        row_shares=[3, 2],
    )


def verification_blueprint():
    """Layout of a verification's recording: the scene | delivered data per flight against Q,
    P(Q met) per UE, the summary table.  The time panel opens on ``verify_flight``."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            _scene_column(),
            rrb.Vertical(
                rrb.TimeSeriesView(
                    name="delivered data per flight [Mbit] against Q",
                    origin="verify",
                    contents=["+ verify/delivered/**", "+ verify/Q/**"],
                ),
                rrb.BarChartView(name="P(Q met) per UE [-]", origin="verify/p_met"),
                rrb.TextDocumentView(name="verification", origin="verify/summary"),
            ),
            column_shares=[1, 1],
        ),
        rrb.TimePanel(state="collapsed", timeline=VERIFY_FLIGHT),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def served_share(T_s, tau_s, eta_s=None) -> np.ndarray:
    """The share of segment n in which UE k receives data [-], [N x K]: sum_w eta_n,w,k / T_n
    where the plan has eta (matching, Algorithm 2: the data ride on eta, eq. (19) per pair,
    and tau_n,k only bounds their sum), else tau_n,k / T_n (general IRS usage, no IRS)."""
    T = np.maximum(np.asarray(T_s, float), 1e-12)
    t = np.asarray(tau_s, float) if eta_s is None else np.asarray(eta_s, float).sum(axis=1)
    return t / T[:, None]


def scheduled_ue(T_s, tau_s, eta_s=None) -> np.ndarray:
    """Index of the UE with the largest :func:`served_share` per segment, -1 where nobody
    has :data:`MIN_SHARE` of it (the colour of a segment; its links use the same rule)."""
    share = served_share(T_s, tau_s, eta_s)
    if share.shape[1] == 0:
        return np.full(len(share), -1)
    k = np.argmax(share, axis=1)
    return np.where(share[np.arange(len(k)), k] >= MIN_SHARE, k, -1)


def scene_extent(sc: dict) -> float:
    """The horizontal size of the scene [m]: the largest spread of the UEs, IRSs and
    endpoints in x or y (at least 1 m)."""
    pts = [np.asarray(sc["q_0"], float).reshape(1, 2), np.asarray(sc["q_F"], float).reshape(1, 2)]
    for key in ("q_U", "q_I"):
        a = np.asarray(sc[key], float).reshape(-1, 2)
        if len(a):
            pts.append(a)
    p = np.vstack(pts)
    return float(max(1.0, np.ptp(p[:, 0]), np.ptp(p[:, 1])))


def link_radius(sc: dict) -> float:
    """The radius of a link whose time share is 1 [m]: 0.4 % of the scene's size."""
    return 0.004 * scene_extent(sc)


def segment_links(technique: str, T_s, tau_s, eta_s, W: int) -> list[list[tuple[int, int, float]]]:
    """The links of every segment n: ``links[n] = [(k, w, share), ...]``, UE k served through
    IRS w (``w = -1``: the direct UAV-UE k link) for the time share ``share`` [-] of T_n.

    The link sets are those the closed form counts (:func:`pipeline.model.rate.delivered_mbit`,
    by :func:`pipeline.model.rate.carrier_technique`).  UE k is served in segment n when its
    :func:`served_share` is at least :data:`MIN_SHARE`; it then has its direct link (that
    share), and
    - general IRS usage (eqs. (55)-(56)): every IRS w, with the same share;
    - matching and Algorithm 2 (eq. (19) per pair (w, k)): each IRS w with eta_n,w,k at least
      :data:`MIN_SHARE` of UE k's served time (share eta_n,w,k / T_n), the largest one
      always;
    - no IRS: none."""
    carrier = carrier_technique(technique, eta_s)
    share = served_share(T_s, tau_s, None if carrier in ("general", "no_irs") else eta_s)
    T = np.maximum(np.asarray(T_s, float), 1e-12)
    pair = None
    if carrier in ("matching", "low_complexity"):
        pair = np.asarray(eta_s, float) / T[:, None, None]  # [N x W x K]
    links: list = []
    for n in range(len(T)):
        seg: list[tuple[int, int, float]] = []
        for k in np.flatnonzero(share[n] >= MIN_SHARE).tolist():
            seg.append((k, -1, float(share[n, k])))
            if carrier == "general":
                seg.extend((k, w, float(share[n, k])) for w in range(W))
            elif pair is not None:
                x = pair[n, :, k]
                ws = set(np.flatnonzero(x >= MIN_SHARE * share[n, k]).tolist())
                ws.add(int(np.argmax(x)))
                seg.extend((k, w, float(x[w])) for w in sorted(ws))
        links.append(seg)
    return links


class SceneLogger:
    """Observer that logs one case to a :class:`rerun.RecordingStream` (already given sinks).

    ``scenario`` is the resolved scenario as a dict (``Scenario.to_dict()`` or the archive's
    ``scenario`` metadata), so live and replay log identical entities.  The first exception is
    one warning, after which the logger is inert (the live view must never break a run).
    """

    def __init__(self, rec, scenario: dict, name: str = "case", iterates: bool = True):
        self.rec = rec
        #: False for a verification's recording: no SCA iterates, so no styles of their series
        self.iterates = iterates
        self.name = name
        self._broken = False
        self.sc = scenario
        #: what a verification's recording shows of the plan (set by its replay)
        self.plan_note = ""
        self.K = len(scenario["q_U"])
        self._guard(self._log_static, scenario)

    # -- failure policy
    def _guard(self, fn, *args):
        if self._broken:
            return
        try:
            fn(*args)
        except Exception as e:  # the live view must never break a run
            self._broken = True
            warnings.warn(
                f"live view of {self.name} disabled after {type(e).__name__}: {e}; "
                f"the archive is still written",
                RuntimeWarning,
                stacklevel=3,
            )

    def on_iterate(self, it: Iterate) -> None:
        self._guard(self._log_iterate, it)

    def on_result(self, res: Result) -> None:
        self._guard(self._log_result, res)

    def on_flight(self, res: Result, static_plan: bool = False) -> None:
        """Log the flight of ``res``'s plan (done by :meth:`on_result`).  A verification's
        recording calls it alone, with ``static_plan``: its trajectory is then static, so it
        shows on every timeline (``verify_flight`` too)."""
        self._guard(self._log_flight, res, static_plan)

    # -- geometry
    def _xyz(self, xy, h: float) -> np.ndarray:
        xy = np.asarray(xy, float).reshape(-1, 2)
        return np.column_stack([xy, np.full(len(xy), float(h))])

    def _log_static(self, sc: dict) -> None:
        import rerun as rr

        rec = self.rec
        ue = np.asarray(sc["q_U"], float).reshape(-1, 2)
        irs = np.asarray(sc["q_I"], float).reshape(-1, 2)
        ends = np.asarray([sc["q_0"], sc["q_F"]], float)
        H_A, H_I, H_U = float(sc["H_A"]), float(sc["H_I"]), float(sc["H_U"])
        ext = scene_extent(sc)
        ue_colors = [ue_color(k) for k in range(len(ue))]
        ue_labels = [f"UE {k + 1}" for k in range(len(ue))]
        irs_labels = [f"IRS {w + 1}" for w in range(len(irs))]
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(
            "world/ue",
            rr.Points3D(
                self._xyz(ue, H_U),
                radii=0.01 * ext,
                colors=ue_colors,
                labels=ue_labels,
                show_labels=True,
            ),
            static=True,
        )
        if len(irs):
            half = 0.02 * ext
            rec.log(
                "world/irs",
                rr.Boxes3D(
                    centers=self._xyz(irs, H_I),
                    half_sizes=[(half, half, 0.05 * half)] * len(irs),
                    colors=_IRS_COLOR,
                    fill_mode="solid",
                    labels=irs_labels,
                    show_labels=True,
                ),
                static=True,
            )
            rec.log(
                "world/irs_mast",
                rr.LineStrips3D(
                    [np.vstack([p, [p[0], p[1], H_U]]) for p in self._xyz(irs, H_I)],
                    radii=0.002 * ext,
                    colors=_IRS_COLOR,
                ),
                static=True,
            )
        rec.log(
            "world/endpoints",
            rr.Points3D(
                self._xyz(ends, H_A),
                radii=0.008 * ext,
                colors=_END_COLOR,
                labels=["q_0", "q_F"],
                show_labels=True,
            ),
            static=True,
        )
        # the top view: y mirrored so that it points up, as in the paper's figures
        rec.log("top", rr.Transform3D(mat3x3=np.diag([1.0, -1.0, 1.0])), static=True)
        rec.log(
            "top/ue",
            rr.Points2D(ue, radii=0.02 * ext, colors=ue_colors, labels=ue_labels, show_labels=True),
            static=True,
        )
        if len(irs):
            rec.log(
                "top/irs",
                rr.Points2D(
                    irs, radii=0.015 * ext, colors=_IRS_COLOR, labels=irs_labels, show_labels=True
                ),
                static=True,
            )
        rec.log(
            "top/endpoints",
            rr.Points2D(
                ends, radii=0.01 * ext, colors=_END_COLOR, labels=["q_0", "q_F"], show_labels=True
            ),
            static=True,
        )
        if self.iterates:
            self._log_series_styles()
        rec.log("flight/speed", rr.SeriesLines(names="V_n [m/s]", colors=(90, 90, 90)), static=True)
        for k in range(len(ue)):
            rec.log(
                f"flight/share/ue{k + 1}",
                rr.SeriesLines(names=f"UE {k + 1} served share", colors=ue_color(k)),
                static=True,
            )

    def _log_series_styles(self) -> None:
        import rerun as rr

        rec = self.rec
        rec.log(
            "metrics/energy", rr.SeriesLines(names="E_tot [J]", colors=(31, 119, 180)), static=True
        )
        rec.log(
            "metrics/objective",
            rr.SeriesLines(names="subproblem objective [J]", colors=(255, 127, 14)),
            static=True,
        )
        rec.log("metrics/flight_time", rr.SeriesLines(names="total flight time [s]"), static=True)
        rec.log("metrics/N", rr.SeriesLines(names="path segments N"), static=True)

    def _log_plan(self, q: np.ndarray, T: np.ndarray, tau: np.ndarray, eta, static=False) -> None:
        """The trajectory of a plan, in 3-D and in the top view, coloured by
        :func:`scheduled_ue`, at the stream's time (or static)."""
        import rerun as rr

        rec = self.rec
        ext = scene_extent(self.sc)
        sched = scheduled_ue(T, tau, eta)
        colors = [_IDLE_COLOR if k < 0 else ue_color(int(k)) for k in sched]
        q3 = self._xyz(q, float(self.sc["H_A"]))
        rec.log(
            "world/trajectory",
            rr.LineStrips3D(np.stack([q3[:-1], q3[1:]], axis=1), radii=0.004 * ext, colors=colors),
            static=static,
        )
        rec.log(
            "top/trajectory",
            rr.LineStrips2D([q], radii=0.0015 * ext, colors=(60, 60, 60)),
            static=static,
        )
        rec.log(
            "top/scheduled",
            rr.LineStrips2D(np.stack([q[:-1], q[1:]], axis=1), radii=0.005 * ext, colors=colors),
            static=static,
        )

    def _log_iterate(self, it: Iterate) -> None:
        import rerun as rr

        rec = self.rec
        rec.set_time(TIMELINE, sequence=int(it.iteration))
        q = np.asarray(it.q_m, float)
        T = np.asarray(it.T_s, float)
        tau = np.asarray(it.tau_s, float)
        self._log_plan(q, T, tau, it.eta_s)
        n = np.arange(len(T), dtype=float)
        rec.log("profile/speed", rr.BarChart(speeds(q, T), abscissa=n, color=(90, 90, 90)))
        for k in range(tau.shape[1]):
            rec.log(f"profile/tau/ue{k + 1}", rr.BarChart(tau[:, k], abscissa=n, color=ue_color(k)))
        if it.eta_s is not None:
            eta = np.asarray(it.eta_s, float)
            for k in range(eta.shape[2]):
                rec.log(
                    f"profile/eta/ue{k + 1}",
                    rr.BarChart(eta[:, :, k].sum(axis=1), abscissa=n, color=ue_color(k)),
                )
            rec.log("profile/eta_full", rr.Tensor(eta, dim_names=["segment", "irs", "ue"]))
        if np.isfinite(it.energy_j):
            rec.log("metrics/energy", rr.Scalars(float(it.energy_j)))
        if np.isfinite(it.objective_j):
            rec.log("metrics/objective", rr.Scalars(float(it.objective_j)))
        rec.log("metrics/flight_time", rr.Scalars(float(np.sum(T))))
        rec.log("metrics/N", rr.Scalars(float(len(T))))
        refined = f", refinement {it.refinement}" if it.refinement else ""
        if it.coarsening > 1:  # solvers/coarse.py: not a plan of the problem at N
            refined += f", coarse phase ({it.coarsening} segments merged)"
        rec.log(
            "solver/status",
            rr.TextLog(
                f"iteration {it.iteration}: {it.solver_status}, E_tot = {it.energy_j:.6g} J, "
                f"objective = {it.objective_j:.6g} J, N = {len(T)}{refined}",
                level=iterate_level(it.solver_status),
            ),
        )

    def _log_result(self, res: Result) -> None:
        import rerun as rr

        self.rec.set_time(TIMELINE, sequence=int(res.iterations))
        data = ", ".join(f"{d:.6g}" for d in np.atleast_1d(res.data_mbit))
        verdict = judge_result(res)
        self.rec.log(
            "solver/status",
            rr.TextLog(
                f"result: {verdict.detail()}; status {res.status}, E_tot = {res.energy_j:.6g} J, "
                f"data = [{data}] Mbit",
                level=verdict.level,
            ),
        )
        self._log_flight(res)

    def _log_flight(self, res: Result, static_plan: bool = False) -> None:
        """The flight of the final plan on ``flight_time``/``flight_segment``: the UAV at q[n]
        for the T_n of segment n (the model evaluates segment n's rate there), its links, its
        speed and the served shares; then the UAV at q_F."""
        import rerun as rr

        rec = self.rec
        q = np.asarray(res.q_m, float)
        T = np.asarray(res.T_s, float)
        tau = np.asarray(res.tau_s, float)
        if len(T) == 0 or q.shape != (len(T) + 1, 2) or tau.shape != (len(T), self.K):
            return  # no plan (a case that failed before its first iterate)
        sc = self.sc
        irs = self._xyz(sc["q_I"], float(sc["H_I"]))
        ue = self._xyz(sc["q_U"], float(sc["H_U"]))
        H_A = float(sc["H_A"])
        ext, r1 = scene_extent(sc), link_radius(sc)
        links = segment_links(res.technique, T, tau, res.eta_s, len(irs))
        share = served_share(T, tau, res.eta_s)
        V = speeds(q, T)
        t = np.concatenate([[0.0], np.cumsum(T)])
        verdict = judge_result(res)
        rec.reset_time()  # the flight rows carry the flight timelines only
        if static_plan:
            self._log_plan(q, T, tau, res.eta_s, static=True)
        for n in range(len(T) + 1):
            rec.set_time(FLIGHT_TIME, duration=float(t[n]))
            rec.set_time(FLIGHT_SEGMENT, sequence=n)
            uav = np.array([q[n, 0], q[n, 1], H_A])
            if n == 0:
                if not static_plan:
                    self._log_plan(q, T, tau, res.eta_s)
                rec.log(
                    "flight/status",
                    rr.TextLog(
                        f"the final plan ({verdict.detail()}): N = {len(T)} segments, "
                        f"{t[-1]:.6g} s, E_tot = {res.energy_j:.6g} J",
                        level=verdict.level,
                    ),
                )
            rec.log(
                "world/uav", rr.Points3D([uav], radii=0.012 * ext, colors=_UAV_COLOR, labels="UAV")
            )
            rec.log("top/uav", rr.Points2D([q[n]], radii=0.02 * ext, colors=_UAV_COLOR))
            seg = links[n] if n < len(T) else []
            direct = [(k, x) for k, w, x in seg if w < 0]
            via = [(k, w, x) for k, w, x in seg if w >= 0]
            rec.log(
                "world/links/direct",
                rr.LineStrips3D(
                    [[uav, ue[k]] for k, _ in direct],
                    radii=[max(r1 * x, LINK_FLOOR * r1) for _, x in direct],
                    colors=[ue_color(k) for k, _ in direct],
                ),
            )
            rec.log(
                "world/links/irs",
                rr.LineStrips3D(
                    [[uav, irs[w], ue[k]] for k, w, _ in via],
                    radii=[max(r1 * x, LINK_FLOOR * r1) for _, _, x in via],
                    colors=[ue_color(k) for k, _, _ in via],
                ),
            )
            if n == len(T):
                rec.log("flight/status", rr.TextLog(f"t = {t[n]:.4g} s: at q_F", level="INFO"))
                continue
            rec.log("flight/speed", rr.Scalars(float(V[n])))
            for k in range(self.K):
                rec.log(f"flight/share/ue{k + 1}", rr.Scalars(float(share[n, k])))
            served = ", ".join(_served_text(k, x, via, res.technique, len(irs)) for k, x in direct)
            rec.log(
                "flight/status",
                rr.TextLog(
                    f"segment {n}: t = {t[n]:.4g} s, T_n = {T[n]:.4g} s, V_n = {V[n]:.4g} m/s; "
                    + (f"serving {served}" if served else "nobody served"),
                    level="INFO",
                ),
            )
        rec.reset_time()  # nothing after the flight carries its times


def _served_text(k: int, share: float, via: list, technique: str, W: int) -> str:
    """``UE k (served share; IRS w: eta share, ...)`` for the flight log."""
    if technique == "general":
        how = f"; through all {W} IRSs" if W else ""
    else:
        how = "".join(f"; IRS {w + 1}: {x:.2f}" for kk, w, x in via if kk == k)
    return f"UE {k + 1} ({share:.2f}{how})"


def log_verification(rec, v: dict, name: str) -> None:
    """A verification (``/verify/delivered`` decoded, :mod:`pipeline.store.messages`): the data
    delivered to each UE in every flight [Mbit] against its Q [Mbit] (timeline
    ``verify_flight``), P(Q met) per UE [-] and a table of the per-UE statistics."""
    import rerun as rr

    Q = np.asarray(v["Q_mbit"], float)
    D = np.asarray(v["delivered_mbit"], float).reshape(-1, len(Q))
    F, K = D.shape
    m = np.arange(F)
    for k in range(K):
        rec.log(
            f"verify/delivered/ue{k + 1}",
            rr.SeriesPoints(names=f"UE {k + 1} delivered", colors=ue_color(k), marker_sizes=1.5),
            static=True,
        )
        rec.log(
            f"verify/Q/ue{k + 1}",
            rr.SeriesLines(names=f"Q, UE {k + 1}", colors=ue_color(k), widths=1.0),
            static=True,
        )
        rec.send_columns(
            f"verify/delivered/ue{k + 1}",
            indexes=[rr.TimeColumn(VERIFY_FLIGHT, sequence=m)],
            columns=rr.Scalars.columns(scalars=D[:, k]),
        )
        ends = m[[0, -1]] if F > 1 else m
        rec.send_columns(
            f"verify/Q/ue{k + 1}",
            indexes=[rr.TimeColumn(VERIFY_FLIGHT, sequence=ends)],
            columns=rr.Scalars.columns(scalars=np.full(len(ends), Q[k])),
        )
    p = np.asarray(v["p_met"], float)
    rec.log("verify/p_met", rr.BarChart(p, abscissa=np.arange(K) + 0.5), static=True)
    chi = v["chi_mbit"]
    chi_k = np.broadcast_to(np.asarray(chi, float), (K,))
    rows = [
        "| UE | Q [Mbit] | chi [Mbit] | planned [Mbit] | mean [Mbit] | 5 % quantile [Mbit] "
        "| P(Q met) |",
        "|---|---|---|---|---|---|---|",
    ]
    for k in range(K):
        rows.append(
            f"| {k + 1} | {Q[k]:.6g} | {chi_k[k]:.4g} | {v['planned_mbit'][k]:.6g} "
            f"| {v['mean_mbit'][k]:.6g} | {v['p5_mbit'][k]:.6g} "
            f"| {p[k]:.4f} +- {v['p_met_se'][k]:.4f} |"
        )
    s = v["settings"]
    text = (
        f"# {name}\n\n{v['technique']}, {F} flights, LoS {s.get('los')}, blockage "
        f"{s.get('blockage')}, seed {s.get('seed')}; E_tot = {v['energy_j']:.6g} J; "
        f"P(every UE met) = {v['p_all_met']:.4f}\n\n" + "\n".join(rows) + "\n"
    )
    rec.log("verify/summary", rr.TextDocument(text, media_type="text/markdown"), static=True)
