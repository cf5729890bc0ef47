"""The tasks: their shared rules (rules.py) and a registry of tasks, one file each (single.py, four.py).

`get("four")` is the four-block task (a registry.Task: its blocks, where they start, an episode's length, the
contact budget, the demonstrator's settings, its success rule); `names()` lists the tasks and `register(Task(...))`
adds one (docs/tasks.md). The rules' names are this package's: `tasks.BLUE`, `tasks.Rules`, `tasks.outcome`, ...
"""
from ptejax.sim.tasks.rules import (BLUE, FAILURE, FAILURES, YELLOW, Rules, block_status, box_side,  # noqa: F401
                                    held_by, in_box, off_table, outcome, own_and_other, placement, side_sign)
from ptejax.sim.tasks.registry import (BLOCK_FEATURES, DEMONSTRATORS, BlockCounts, Task, get,  # noqa: F401
                                       names, register)
from ptejax.sim.tasks import four, single  # noqa: F401,E402  (each registers its task)
