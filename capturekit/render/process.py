"""The start of a pooled rendering process: tied to its parent first, then its renderer.

Light on purpose: a spawned process imports this module (and what its arguments need)
before anything else of capturekit, so that it dies with its parent from its first moments
on, even if the parent is killed while the process is still importing the renderer.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from capturekit.core.config.scenario import Scenario


def start_render_process(parent_pid: int, scenario: Scenario) -> None:
    """A pool's initializer (``initargs=(os.getpid(), scenario)``): killed with the parent,
    which may already be gone, then this process's renderer made (``render.worker``)."""
    from capturekit.io.atomic import die_with_parent

    die_with_parent()
    if os.getppid() != parent_pid:  # the parent died before the kernel was told
        os._exit(1)
    from capturekit.render.worker import init_worker

    init_worker(scenario, pooled=True)
