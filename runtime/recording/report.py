"""Pictures of a run: resource levels, robot Gantt chart, floor plan, verification path.

``write_report(log, out)`` draws a ``RunLog`` (see ``mrta.runtime.runlog`` and
docs/report.md) into PNGs plus one HTML page showing them together:

* ``levels.png``   one panel per region: each resource over time, its threshold as a
                   dashed line with the forbidden side shaded, repairs marked on top;
* ``bars.png``     the Fig. 6 view: bars per region and resource at the start and after
                   each repair, the threshold as a black tick (pale bars: no threshold);
* ``gantt.png``    one row per robot: travelling, loading/unloading, broken down;
* ``floorplan.png`` regions, walls and every robot's path (a cross where one failed);
* ``verification.png`` the resource planning tree's chosen lasso, one node per step
                   (automaton state, region), coloured by stage;
* ``index.html``   all of the above, with the task table.

matplotlib runs on the Agg backend: no display is needed.
"""

from __future__ import annotations

import html
import itertools
import math
import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
from matplotlib.artist import Artist
from matplotlib.figure import Figure
from matplotlib.patches import FancyBboxPatch, Rectangle

from mrta.runtime.runlog import RunLog, TaskRecord

DPI = 90
# tab10, in the order regions appear: the same colours the simulator paints the zones.
REGION_COLOURS: Sequence[Any] = matplotlib.colormaps["tab10"].colors  # type: ignore[attr-defined]  # a ListedColormap
RESOURCE_COLOURS = ("#1f77b4", "#9467bd", "#d62728", "#8c564b", "#2ca02c", "#ff7f0e", "#17becf", "#7f7f7f")
STATUS_COLOURS = {"moving": "#6baed6", "servicing": "#fd8d3c", "failed": "#252525"}
STAGE_COLOURS = {"pre": "#74c476", "end": "#969696"}
SUFFIX_COLOURS = ("#6baed6", "#fd8d3c", "#9e9ac8", "#fdd0a2", "#c7e9c0")


def _resource_colour(log: RunLog, resource: str) -> str:
    names = sorted(log.units) or sorted({r for s in log.samples for cells in s.readings.values() for r in cells})
    index = names.index(resource) if resource in names else len(names)
    return RESOURCE_COLOURS[index % len(RESOURCE_COLOURS)]


def _label(log: RunLog, region_id: str) -> str:
    for r in log.regions:
        if r.id == region_id:
            return f"{r.id} {r.name}".strip()
    return region_id


def _end_time(log: RunLog) -> float:
    times = [s.t for s in log.samples] + [seg.end for seg in log.segments] + [e.t for e in log.events]
    times += [t.ended for t in log.tasks if t.ended is not None]
    return max(times, default=1.0) or 1.0


def _start_time(log: RunLog) -> float:
    """Where the time axes begin: shortly before the first thing happens.

    A live run's simulator clock starts with its process, so the first tens of simulated
    seconds pass while the monitor, inference and allocator start up and nothing changes;
    the axes skip that stretch (each picture says so) rather than draw it empty.
    """
    end = _end_time(log)
    marks = [s.t for s in log.samples[1:]] + [seg.start for seg in log.segments] + [t.started for t in log.tasks]
    marks += [e.t for e in log.events]
    first = min(marks, default=0.0)
    if first <= 0.1 * end:
        return 0.0  # nothing worth skipping
    return max(0.0, first - 0.04 * (end - first))


def _time_label(start: float) -> str:
    return "simulated time [s]" + (f"  (0–{start:.0f} s: processes starting, nothing happens)" if start > 0 else "")


def broken_regions(log: RunLog) -> list[str]:
    """Regions whose final readings break a threshold, in words ("p1 Instrument Room: water 3 L, at least 8 L")."""
    if not log.samples:
        return []
    final = log.samples[-1].readings
    out = []
    for region in log.regions:
        held = final.get(region.id, {})
        for res, threshold in region.thresholds.items():
            amount = held.get(res, 0.0)
            unit = log.units.get(res, "")
            if threshold > 0 and amount < threshold - 1e-9:
                out.append(f"{_label(log, region.id)}: {res} {amount:g} {unit}, needs at least {threshold:g}".strip())
            elif threshold < 0 and amount > -threshold + 1e-9:
                out.append(f"{_label(log, region.id)}: {res} {amount:g} {unit}, allows at most {-threshold:g}".strip())
    return out


def verdict(log: RunLog) -> tuple[bool, str, list[str]]:
    """(verified, headline, reasons): what the top of the page says.

    Verified means the environment LTL held by the run's own record (the monitor's last
    verification, or the solver report a run log carries) and no region ends below or
    above a threshold; otherwise the reasons say which region breaks what, and what the
    run left undone.
    """
    doc = log.verification or {}
    formula = str(doc.get("formula", "") or "the environment LTL")
    cycles = doc.get("suffix_cycles")
    broken = broken_regions(log)
    satisfied = bool(doc.get("satisfied", True)) if doc else not broken
    reasons = list(broken)
    if doc and not doc.get("satisfied", True) and not broken:
        recorded = doc.get("reasons")
        said = [str(r) for r in recorded if r] if isinstance(recorded, list) else []
        reasons += said or ["the monitor's last verification did not hold"]
    for task in log.tasks:
        if task.status == "running":
            reasons.append(f"{task.id} at {_label(log, task.region)} still running when the run ended")
    latest = {e.region: e for e in log.events if e.kind == "failsafe"}  # one line per region
    reasons += [f"fail-safe at {_label(log, e.region)}: {e.detail}" for e in latest.values()]
    verified = satisfied and not broken
    if verified:
        cycles_text = f" for {cycles} suffix cycles" if cycles else ""
        source = "" if doc else " (no verification record: judged on the final readings)"
        return True, f"Verified: {formula} holds{cycles_text}; every region meets its thresholds{source}.", reasons
    return False, f"NOT verified: {formula} does not hold at the end of the run.", reasons


# --- resource levels over time --------------------------------------------------------
def draw_levels(log: RunLog, path: Path) -> Path:
    regions = [r for r in log.regions if any(r.id in s.readings and s.readings[r.id] for s in log.samples)]
    cols = 3 if len(regions) > 4 else 2
    rows = max(1, math.ceil(len(regions) / cols))
    fig = Figure(figsize=(4.0 * cols, 2.3 * rows + 0.6), dpi=DPI)
    end = _end_time(log)
    start = _start_time(log)
    axes = fig.subplots(rows, cols, squeeze=False, sharex=True)
    for ax, region in zip(axes.flat, regions, strict=False):
        resources = sorted({r for s in log.samples for r in s.readings.get(region.id, {})})
        top = 0.0
        for res in resources:
            ts = [s.t for s in log.samples] + [end]
            ys = [s.readings.get(region.id, {}).get(res, 0.0) for s in log.samples]
            ys.append(ys[-1])
            top = max(top, *ys)
            unit = log.units.get(res, "")
            ax.step(
                ts, ys, where="post", color=_resource_colour(log, res), lw=1.8, label=f"{res} [{unit}]" if unit else res
            )
        for res, threshold in region.thresholds.items():
            if not threshold:
                continue
            colour = _resource_colour(log, res)
            level = abs(threshold)
            top = max(top, level)
            ax.axhline(level, color=colour, ls="--", lw=1)
            # Shade the side of the threshold that breaks the requirement (hatched: visible in print too).
            band = (0, level) if threshold > 0 else (level, level * 10 + 10)
            ax.axhspan(*band, facecolor=colour, alpha=0.10, lw=0)
            ax.axhspan(*band, facecolor="none", edgecolor=colour, alpha=0.28, hatch="///", lw=0)
        for task in log.tasks:
            if task.region == region.id:
                ax.axvspan(
                    task.started, task.ended if task.ended is not None else end, color="#999999", alpha=0.12, lw=0
                )
        ax.set_ylim(0, top * 1.15 + 1)
        ax.set_xlim(start, end)
        units = {log.units.get(r, "") for r in resources}
        ax.set_ylabel(f"amount [{units.pop()}]" if len(units) == 1 and "" not in units else "amount", fontsize=8)
        ax.set_title(
            _label(log, region.id), fontsize=9, color=REGION_COLOURS[log.regions.index(region) % 10], loc="left"
        )
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.25)
        ax.legend(fontsize=6.5, loc="best", framealpha=0.85)
    for ax in list(axes.flat)[len(regions) :]:
        ax.set_axis_off()
    for ax in axes[-1]:
        ax.set_xlabel("simulated time [s]", fontsize=8)
    # The bottom row may be short: label the time axis of the last panel in every column.
    for i in range(len(regions), rows * cols):
        above = i - cols
        if above >= 0:
            axes.flat[above].set_xlabel("simulated time [s]", fontsize=8)
            axes.flat[above].tick_params(labelbottom=True)
    skipped = f"\ntime from {start:.0f} s: before it, processes were starting and nothing changed" if start else ""
    fig.suptitle(
        f"{log.title or log.site}: resource levels (dashed: threshold, hatched: not allowed, grey: a repair running)"
        + skipped,
        fontsize=10,
    )
    fig.tight_layout()
    return _save(fig, path)


# --- Fig. 6-style bar charts ------------------------------------------------------------
def _moments(log: RunLog) -> list[tuple[str, dict[str, dict[str, float]]]]:
    """The readings at the start and after each task ended (what Fig. 6 shows panel by panel)."""
    if not log.samples:
        return []
    out = [("start", log.samples[0].readings)]
    for task in sorted((t for t in log.tasks if t.ended is not None), key=lambda t: t.ended or 0.0):
        after = [s for s in log.samples if s.t <= (task.ended or 0.0) + 1e-6]
        if after:
            title = task.label or f"{task.region}: {task.status}"
            out.append((f"t={task.ended:.0f}s  {title}", after[-1].readings))
    return out


def draw_bars(log: RunLog, path: Path, max_panels: int = 9) -> Path:
    moments = _moments(log)[:max_panels]
    regions = [r for r in log.regions if any(s.readings.get(r.id) for s in log.samples)]
    resources = sorted({res for s in log.samples for cells in s.readings.values() for res in cells})
    cols = 3 if len(moments) > 4 else 2
    rows = max(1, math.ceil(len(moments) / cols))
    fig = Figure(figsize=(4.2 * cols, 2.4 * rows + 0.8), dpi=DPI)
    axes = fig.subplots(rows, cols, squeeze=False, sharey=True)
    width = 0.8 / max(1, len(resources))
    peak = max((v for _, st in moments for cells in st.values() for v in cells.values()), default=1.0)
    for ax, (title, state) in zip(axes.flat, moments, strict=False):
        for k, res in enumerate(resources):
            for i, region in enumerate(regions):
                amount = state.get(region.id, {}).get(res)
                if amount is None:
                    continue
                threshold = region.thresholds.get(res, 0.0)
                x = i + (k - (len(resources) - 1) / 2) * width
                broken = (threshold > 0 and amount < threshold - 1e-9) or (threshold < 0 and amount > -threshold + 1e-9)
                ax.bar(
                    x,
                    amount,
                    width * 0.92,
                    color=_resource_colour(log, res),
                    alpha=0.3 if not threshold else 1.0,
                    edgecolor="#d62728" if broken else "none",
                    linewidth=1.6 if broken else 0,
                )
                if threshold:
                    ax.plot([x - width / 2, x + width / 2], [abs(threshold)] * 2, color="black", lw=1.6)
        ax.set_xticks(range(len(regions)), [r.id for r in regions], fontsize=7.5)
        ax.set_title(title, fontsize=8, loc="left")
        ax.tick_params(axis="y", labelsize=7)
        ax.set_ylim(0, peak * 1.1)
        ax.grid(axis="y", alpha=0.25)
    for ax in list(axes.flat)[len(moments) :]:
        ax.set_axis_off()
    for ax in axes[:, 0]:
        ax.set_ylabel("amount (unit: legend)", fontsize=8)
    handles: list[Artist] = [Rectangle((0, 0), 1, 1, color=_resource_colour(log, r)) for r in resources]
    handles += [
        Rectangle((0, 0), 1, 1, fc="white", ec="#d62728", lw=1.6),
        matplotlib.lines.Line2D([], [], color="black", lw=1.6),
    ]
    names = [f"{r} [{log.units.get(r, '')}]".replace(" []", "") for r in resources] + ["breaks threshold", "threshold"]
    fig.legend(handles, names, loc="lower center", ncol=len(names), fontsize=7.5, frameon=False)
    fig.suptitle("Resources per region after each repair (pale: no threshold on it)", fontsize=10)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    return _save(fig, path)


# --- Gantt chart ----------------------------------------------------------------------------
def _task_regions(log: RunLog) -> dict[str, str]:
    return {t.id: t.region for t in log.tasks}


def draw_gantt(log: RunLog, path: Path) -> Path:
    robots = [r.id for r in log.robots] or sorted({s.robot for s in log.segments})
    fig = Figure(figsize=(10, 0.45 * len(robots) + 1.9), dpi=DPI)
    ax = fig.add_subplot()
    end = _end_time(log)
    start = _start_time(log)
    row = {rid: i for i, rid in enumerate(robots)}
    for seg in log.segments:
        if seg.robot not in row:
            continue
        y = row[seg.robot]
        if seg.status == "failed":
            ax.barh(y, end - seg.start, left=seg.start, height=0.5, color=STATUS_COLOURS["failed"], alpha=0.25)
            ax.plot(seg.start, y, marker="X", color="#d62728", ms=11)
            continue
        colour = STATUS_COLOURS.get(seg.status, "#bdbdbd")
        ax.barh(
            y, max(seg.end - seg.start, end / 500), left=seg.start, height=0.6, color=colour, edgecolor="white", lw=0.3
        )
    # Over each robot's bars for one task: the room it serves (what an operator knows), cut to fit.
    regions = _task_regions(log)
    spans: dict[tuple[str, str], list[float]] = {}
    for seg in log.segments:
        if seg.task and seg.robot in row and seg.status != "failed":
            span = spans.setdefault((seg.robot, seg.task), [seg.start, seg.end])
            span[0], span[1] = min(span[0], seg.start), max(span[1], seg.end)
    px_per_s = 10 * DPI * 0.85 / max(1e-9, (end - start) * 1.02)
    for (robot, task_id), (t0, t1) in spans.items():
        region = regions.get(task_id) or next((s.region for s in log.segments if s.task == task_id and s.region), "")
        text = _label(log, region) if region else task_id
        fits = max(2, int((t1 - t0) * px_per_s / 4.6))
        if len(text) > fits:
            text = text[: max(2, fits - 1)].rstrip() + "…" if fits > 3 else region or text[:fits]
        ax.text(t0, row[robot] - 0.38, text, fontsize=6.5, va="bottom", color="#333333", clip_on=True)
    for rid in robots:
        if not any(s.robot == rid for s in log.segments):
            ax.text(start + (end - start) * 0.005, row[rid], "idle all run", fontsize=7, va="center", color="#888888")
    for task in log.tasks:
        ax.axvline(task.started, color="#bbbbbb", lw=0.6, zorder=0)
    ax.set_yticks(range(len(robots)), robots, fontsize=8)
    ax.set_ylim(len(robots) - 0.4, -0.75)
    ax.set_xlim(start, start + (end - start) * 1.02)
    ax.set_xlabel(_time_label(start), fontsize=8)
    ax.tick_params(axis="x", labelsize=7)
    ax.grid(axis="x", alpha=0.25)
    handles: list[Artist] = [Rectangle((0, 0), 1, 1, color=STATUS_COLOURS[k]) for k in ("moving", "servicing")]
    handles.append(matplotlib.lines.Line2D([], [], marker="X", color="#d62728", ls="", ms=9))
    # Below the chart, never over a bar or a label.
    fig.legend(
        handles,
        ["travelling", "loading / unloading", "broke down"],
        fontsize=7.5,
        loc="lower center",
        ncol=3,
        frameon=False,
    )
    ax.set_title(
        "Robot tasks over time, labelled by the room served (thin grey lines: a task starts)", fontsize=10, loc="left"
    )
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    return _save(fig, path)


# --- floor plan ------------------------------------------------------------------------------
def draw_floorplan(log: RunLog, path: Path) -> Path:
    xs = [r.center[0] for r in log.regions]
    ys = [r.center[1] for r in log.regions]
    for ob in log.obstacles:
        xs += [ob.min[0], ob.max[0]]
        ys += [ob.min[1], ob.max[1]]
    for track in log.tracks.values():
        xs += [p[1] for p in track]
        ys += [p[2] for p in track]
    # Room below the lowest tiles for their wrapped names.
    bounds = log.bounds or (min(xs) - 2, min(ys) - 2.8, max(xs) + 2, max(ys) + 2)
    w, h = bounds[2] - bounds[0], bounds[3] - bounds[1]
    fig = Figure(figsize=(min(12.0, 1.0 + 8.0 * w / max(w, h) * 1.2), 1.0 + 8.0 * h / max(w, h)), dpi=DPI)
    ax = fig.add_subplot()
    ax.add_patch(Rectangle(bounds[:2], w, h, fc="#f4f3ee", ec="#999999"))
    for i, r in enumerate(log.regions):
        colour = REGION_COLOURS[i % 10]
        ax.add_patch(
            FancyBboxPatch(
                (r.center[0] - 1, r.center[1] - 1), 2, 2, boxstyle="round,pad=0.02", fc=colour, alpha=0.25, ec=colour
            )
        )
        # Whole names, wrapped under the tile (a cut name is a riddle to an operator).
        ax.text(
            r.center[0],
            r.center[1] - 1.15,
            textwrap.fill(f"{r.id} {r.name}".strip(), 18),
            ha="center",
            va="top",
            fontsize=7,
            color="#333333",
            linespacing=1.1,
        )
    for ob in log.obstacles:
        ax.add_patch(Rectangle(ob.min, ob.max[0] - ob.min[0], ob.max[1] - ob.min[1], fc="#555555", ec="none"))
    colours: Sequence[Any] = matplotlib.colormaps["Dark2"].colors  # type: ignore[attr-defined]
    for k, robot in enumerate(log.robots):
        track = log.tracks.get(robot.id, [])
        if not track:
            continue
        colour = colours[k % len(colours)]
        tx, ty = [p[1] for p in track], [p[2] for p in track]
        moved = len(track) > 1 and (max(tx) - min(tx) > 0.05 or max(ty) - min(ty) > 0.05)
        ax.plot(
            tx,
            ty,
            color=colour,
            lw=1.6 if moved else 0,
            alpha=0.85,
            marker=None if moved else "o",
            label=robot.id if moved else f"{robot.id} (idle)",
        )
        ax.plot(tx[0], ty[0], marker="o", ms=5, color=colour, mec="white")
        failed = [e for e in log.events if e.kind == "robot_failed" and e.robot == robot.id]
        if failed:
            at = max((p for p in track if p[0] <= failed[0].t + 1e-6), key=lambda p: p[0], default=track[-1])
            ax.plot(at[1], at[2], marker="X", ms=13, color="#d62728", mec="white", zorder=5)
            ax.annotate(
                f"{robot.id} failed",
                (at[1], at[2]),
                xytext=(6, 6),
                textcoords="offset points",
                fontsize=7,
                color="#d62728",
            )
        else:
            ax.plot(tx[-1], ty[-1], marker="s", ms=5, color=colour, mec="white")
    ax.set_xlim(bounds[0], bounds[2])
    ax.set_ylim(bounds[1], bounds[3])
    ax.set_aspect("equal")
    ax.tick_params(labelsize=7)
    ax.set_xlabel("x [m]", fontsize=8)
    ax.set_ylabel("y [m]", fontsize=8)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0), title="robots", title_fontsize=7)
    ax.set_title("Floor plan and robot paths (circle: start, square: end, cross: failure)", fontsize=10, loc="left")
    fig.tight_layout()
    return _save(fig, path)


# --- verification path -----------------------------------------------------------------------
def _stage_colour(stage: str) -> str:
    if stage in STAGE_COLOURS:
        return STAGE_COLOURS[stage]
    digits = "".join(ch for ch in stage if ch.isdigit())
    return SUFFIX_COLOURS[(int(digits or 1) - 1) % len(SUFFIX_COLOURS)]


def draw_verification(log: RunLog, path: Path) -> Path | None:
    doc = log.verification or {}
    nodes = doc.get("path")
    if not isinstance(nodes, list) or not nodes:
        return None
    repairs = doc.get("repairs")
    repaired = {str(r.get("region")) for r in repairs if isinstance(r, dict)} if isinstance(repairs, list) else set()
    per_row = 8
    rows = math.ceil(len(nodes) / per_row)
    fig = Figure(figsize=(11, 1.35 * rows + 1.4), dpi=DPI)
    ax = fig.add_subplot()
    positions = []
    for i in range(len(nodes)):
        r, c = divmod(i, per_row)
        # Boustrophedon layout: the path snakes, so consecutive nodes stay side by side.
        col = c if r % 2 == 0 else per_row - 1 - c
        positions.append((col * 1.35, -r * 1.35))
    for (x0, y0), (x1, y1) in itertools.pairwise(positions):
        ax.annotate(
            "",
            (x1, y1),
            (x0, y0),
            arrowprops={"arrowstyle": "-|>", "color": "#777777", "lw": 1, "shrinkA": 20, "shrinkB": 20},
        )
    for i, (node, (x, y)) in enumerate(zip(nodes, positions, strict=True)):
        stage = str(node.get("stage", ""))
        region = node.get("region") or "q0"
        ax.add_patch(
            FancyBboxPatch(
                (x - 0.5, y - 0.38),
                1.0,
                0.76,
                boxstyle="round,pad=0.04",
                fc=_stage_colour(stage),
                ec="#333333",
                lw=2.2 if region in repaired and stage == "pre" else 0.6,
            )
        )
        ax.text(x, y + 0.12, f"s{node.get('state')} · {region}", ha="center", va="center", fontsize=8, weight="bold")
        ax.text(x, y - 0.17, f"#{i} {stage}", ha="center", va="center", fontsize=6.5, color="#333333")
    stages = list(dict.fromkeys(str(n.get("stage", "")) for n in nodes))
    handles = [Rectangle((0, 0), 1, 1, color=_stage_colour(s)) for s in stages]
    ax.legend(
        handles, stages, loc="upper center", bbox_to_anchor=(0.5, -0.02), ncol=len(stages), fontsize=8, frameon=False
    )
    ax.set_xlim(-0.8, (per_row - 1) * 1.35 + 0.8)
    ax.set_ylim(-(rows - 1) * 1.35 - 0.7, 0.7)
    ax.set_aspect("equal")
    ax.set_axis_off()
    formula = doc.get("formula", "")
    status = "verified" if doc.get("satisfied") else "not verified"
    ax.set_title(
        f"Resource planning tree: the chosen path for {formula} ({status}; node = automaton state · region; thick: repaired)",
        fontsize=9,
        loc="left",
    )
    fig.tight_layout()
    return _save(fig, path)


# --- the page -------------------------------------------------------------------------------
def task_summary(log: RunLog, task: TaskRecord) -> str:
    """The "what" of a task: its label, else the room and what it lacked or had too much of."""
    if task.label:
        return task.label
    moved = [f"+{a:g} {log.units.get(r, '')} {r}".replace("  ", " ") for r, a in task.delivered.items()]
    moved += [f"−{a:g} {log.units.get(r, '')} {r}".replace("  ", " ") for r, a in task.removed.items()]
    return f"repair {_label(log, task.region)}" + (f" ({', '.join(moved)})" if moved else "")


def _verdict_html(log: RunLog) -> str:
    ok, headline, reasons = verdict(log)
    items = "".join(f"<li>{html.escape(r)}</li>" for r in reasons)
    return (
        f'<section id="verdict" class="{"ok" if ok else "bad"}"><p class="headline">{html.escape(headline)}</p>'
        + (f"<ul>{items}</ul>" if items else "")
        + "</section>"
    )


def _html(log: RunLog, images: Sequence[Path], snapshots: Sequence[str]) -> str:
    rows = []
    for t in log.tasks:
        end = f"{t.ended:.1f}" if t.ended is not None else "-"
        moved = ", ".join(f"{r} {a:g}" for r, a in {**t.delivered, **t.removed}.items()) or "-"
        rows.append(
            "<tr>"
            + "".join(
                f"<td>{html.escape(str(v))}</td>"
                for v in (
                    t.id,
                    task_summary(log, t),
                    t.formula,
                    " → ".join(t.visits),
                    ", ".join(t.robots),
                    f"{t.started:.1f}",
                    end,
                    t.status,
                    moved,
                )
            )
            + "</tr>"
        )
    figures = "\n".join(
        f'<figure><img src="{html.escape(p.name)}" alt="{html.escape(p.stem)}"></figure>' for p in images
    )
    shots = "\n".join(
        f'<figure><img src="{html.escape(s)}" alt="scene"><figcaption>{html.escape(s)}</figcaption></figure>'
        for s in snapshots
    )
    failures = [e for e in log.events if e.kind in ("robot_failed", "disturbance", "supplier_dry", "failsafe")]
    incidents = "".join(
        f"<li>t={e.t:.1f}s {html.escape(e.kind)} {html.escape(e.robot or e.region)} {html.escape(e.detail)}</li>"
        for e in failures
    )
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>mrta run: {html.escape(log.title or log.site)}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 1.5rem; color: #222; max-width: 1200px; }}
figure {{ margin: 1rem 0; }} img {{ max-width: 100%; border: 1px solid #ddd; }}
table {{ border-collapse: collapse; font-size: 0.85rem; }} td, th {{ border: 1px solid #ccc; padding: 0.2rem 0.45rem; }}
th {{ background: #f0f0f0; }} .shots {{ display: flex; gap: 1rem; flex-wrap: wrap; }} .shots img {{ max-width: 560px; }}
#verdict {{ border-radius: 6px; padding: 0.6rem 1rem; margin: 0.5rem 0 1rem; }}
#verdict.ok {{ background: #e6f4e6; border: 2px solid #2ca02c; }} #verdict.bad {{ background: #fdeaea; border: 2px solid #d62728; }}
#verdict .headline {{ font-size: 1.25rem; font-weight: 600; margin: 0.2rem 0; }}
</style></head><body>
<h1>{html.escape(log.title or log.site)}</h1>
{_verdict_html(log)}
<p>{len(log.tasks)} tasks, {len(log.robots)} robots, {_end_time(log):.1f} s of simulated time.</p>
<h2>Tasks</h2>
<table><tr><th>task</th><th>what</th><th>formula</th><th>visits</th><th>robots</th><th>start [s]</th><th>end [s]</th><th>status</th><th>moved</th></tr>
{"".join(rows)}</table>
<h2>Incidents</h2><ul>{incidents or "<li>none</li>"}</ul>
<h2>Pictures</h2>
{figures}
<div class="shots">{shots}</div>
</body></html>
"""


def write_report(log: RunLog, out: str | Path, base: str | Path | None = None) -> list[Path]:
    """Draw every picture of ``log`` into ``out`` and write ``index.html``; returns the files."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    images = [
        draw_levels(log, folder / "levels.png"),
        draw_bars(log, folder / "bars.png"),
        draw_gantt(log, folder / "gantt.png"),
        draw_floorplan(log, folder / "floorplan.png"),
    ]
    tree = draw_verification(log, folder / "verification.png")
    if tree is not None:
        images.append(tree)
    # Snapshots are listed relative to the run log; show those that exist next to the page.
    root = Path(base) if base is not None else folder
    shots = [s for s in log.snapshots if (root / s).exists() and (root / s).resolve().parent == folder.resolve()]
    page = folder / "index.html"
    page.write_text(_html(log, images, shots), encoding="utf-8")
    return [*images, page]


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    return path


__all__ = [
    "draw_bars",
    "draw_floorplan",
    "draw_gantt",
    "draw_levels",
    "draw_verification",
    "task_summary",
    "verdict",
    "write_report",
]
