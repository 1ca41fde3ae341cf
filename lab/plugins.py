"""Plug-ins: another package's tasks, failure modes, interventions and hand-off operators.

A package names a module (or a function to call) under the entry-point group `GROUP` in its
metadata; importing it registers its parts with the twin's registries (`scenarios.base.TASKS` and
`FAILURES`, `intervene.interventions.register_intervention`,
`intervene.handoff.register_operator`), each failure mode with its `recoverable` and hooks:

    [project.entry-points."dvrk_twin.plugins"]
    my_parts = "my_package.twin_parts"

`load_plugins()` imports them once per process: the CLI before it reads its arguments, and every
pool worker as it starts (`lab.pool`), so the studies' spawned processes know them too; a script
of the API's calls it itself. A plug-in that fails to load is refused in one line naming it.
"""

from __future__ import annotations

from importlib.metadata import entry_points

from twin.errors import one_line

GROUP = "dvrk_twin.plugins"
_loaded: list[str] | None = None


class PluginError(RuntimeError):
    """A plug-in that could not be loaded; the message names it and why."""


def load_plugins() -> list[str]:
    """Import (or call) every plug-in of `GROUP`, once per process; their names."""
    global _loaded
    if _loaded is None:
        names = []
        for point in sorted(entry_points(group=GROUP), key=lambda p: p.name):
            try:
                target = point.load()
                if callable(target):
                    target()
            except Exception as error:  # noqa: BLE001  (a plug-in may raise anything)
                raise PluginError(
                    f"plug-in {point.name} ({point.value}) failed to load: {one_line(error)}"
                ) from None
            names.append(point.name)
        _loaded = names
    return _loaded
