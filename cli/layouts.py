"""``ppp layouts``: the built-in keypoint layouts (detector keypoint orders) and skeletons."""

from __future__ import annotations

from .common import console, guard


def layouts():
    """List the built-in keypoint layouts (for --keypoints / --joint-map) and skeletons (data_specs/keypoint-layouts.md)."""
    with guard():
        from rich.table import Table

        from ppp_toolkit.io.detections import builtin_layouts, load_any_layout
        from ppp_toolkit.skeleton import BUILTIN_SKELETONS

        t = Table(title="built-in keypoint layouts")
        t.add_column("name")
        t.add_column("keypoints", justify="right")
        t.add_column("targets")
        t.add_column("description")
        for name in builtin_layouts():
            lay = load_any_layout(name)
            from ppp_toolkit.datafiles import builtin_json

            desc = str(builtin_json("keypoint_layouts", name).get("description", ""))
            t.add_row(name, str(lay.n_keypoints), ", ".join(["native", *sorted(lay.targets)]), desc)
        console.print(t)
        console.print(f"skeletons: {', '.join(BUILTIN_SKELETONS)}; any other layout or joint map: a JSON file")
