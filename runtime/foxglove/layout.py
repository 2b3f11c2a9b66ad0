"""A Foxglove layout for a site's recordings and live view, built with the SDK's layout types.

    python -m mrta.runtime.foxglove.layout examples/chemlab > docs/foxglove-layout.json

Left: the 3D panel on ``/scene``, looking down on the floor plan (frame ``site``). Right,
top to bottom: each region's state over time (``/levels/<id>.state``: ok, violated,
being repaired), every resource with a threshold against it (``/levels/<id>.<resource>``,
solid; ``.thresholds.<resource>``, dashed), the monitor's verdict
(``/mrta/<site>/verification/monitor``) and the processes' log (``/log``). The topics are those
``mrta.runtime.foxglove.feed`` logs, so the layout fits any recording of the same site.
"""

from __future__ import annotations

import sys

import foxglove.layouts as fl

from mrta.core.world import World
from mrta.runtime.foxglove.feed import LEVELS_PREFIX, LOG_TOPIC, SCENE_TOPIC
from mrta.runtime.foxglove.scene import FRAME, SiteScene
from mrta.runtime.foxglove.tf import POSES_TOPIC

# tab10, as the report colours regions.
_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f")


def layout(world: World) -> fl.Layout:
    scene = SiteScene(world)
    x0, y0, x1, y1 = scene.bounds
    watched = [r for r in world.regions if r.thresholds]
    plots: list[fl.PlotSeries] = []
    for i, region in enumerate(watched):
        colour = _COLOURS[i % len(_COLOURS)]
        for resource, threshold in region.thresholds.items():
            if not threshold:
                continue
            topic = f"{LEVELS_PREFIX}{region.id}"
            plots.append(
                fl.PlotSeries(
                    value=f"{topic}.{resource}",
                    label=f"{region.id} {resource}",
                    color=colour,
                    line_interpolation="step",
                )
            )
            plots.append(
                fl.PlotSeries(
                    value=f"{topic}.thresholds.{resource}",
                    label=f"{region.id} {resource} threshold",
                    color=colour,
                    line_style="dashed",
                    line_interpolation="step",
                )
            )
    states = [
        fl.StateTransitionsSeries(value=f"{LEVELS_PREFIX}{r.id}.state", label=f"{r.id} {r.name}".strip())
        for r in watched
    ]
    three_d = fl.ThreeDeePanel(
        title="floor plan",
        config=fl.ThreeDeeConfig(
            follow_tf=FRAME,
            follow_mode="follow-none",
            camera_state=fl.ThreeDeeCameraState(
                perspective=False,
                distance=round(max(x1 - x0, y1 - y0) * 1.3, 1),
                target_offset=((x0 + x1) / 2, (y0 + y1) / 2, 0.0),
            ),
            # The robots' frames come from /tf (robot ids are frame ids: follow one by its name).
            topics={
                SCENE_TOPIC: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                POSES_TOPIC: fl.BaseRendererPosesTopicSettings(visible=True),
            },
        ),
    )
    right = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(
                proportion=1,
                content=fl.StateTransitionsPanel(title="region state", config=fl.StateTransitionsConfig(paths=states)),
            ),
            fl.SplitItem(
                proportion=1.5,
                content=fl.PlotPanel(
                    title="resource levels (dashed: threshold)",
                    config=fl.PlotConfig(paths=plots, y_axis_label="amount", show_legend=True),
                ),
            ),
            fl.SplitItem(
                proportion=0.8,
                content=fl.RawMessagesPanel(
                    title="verification",
                    config=fl.RawMessagesConfig(topic_path=f"/mrta/{world.site.name}/verification/monitor"),
                ),
            ),
            fl.SplitItem(
                proportion=1, content=fl.LogPanel(title="processes", config=fl.LogConfig(topic_to_render=LOG_TOPIC))
            ),
        ],
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[fl.SplitItem(proportion=1.4, content=three_d), fl.SplitItem(proportion=1, content=right)],
        )
    )


def main(argv: list[str] | None = None) -> int:
    import json

    from mrta.core.errors import InputError
    from mrta.core.loader import load_world, resolve_world_path

    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m mrta.runtime.foxglove.layout WORLD > layout.json", file=sys.stderr)
        return 2
    try:
        world = load_world(resolve_world_path(args[0]))
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(json.loads(layout(world).to_json()), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
