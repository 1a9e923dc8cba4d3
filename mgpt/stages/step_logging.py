"""Whether the training step running now is one whose logged values Lightning writes.

Lightning writes a training step's `on_step` values only every `trainer.log_every_n_steps`
optimizer steps, yet every `self.log` call pays its bookkeeping (the stored result is moved to the
value's device through a generic walk over its attributes): about 6 ms on one CPU core, a tenth of
a tiny LM step that logs one loss per task. The stages log their secondary metrics only on the
steps Lightning writes; the logs hold the same rows and values, and the other steps skip the cost.
`train/loss` is still logged every step (the progress bar shows it).
"""

from __future__ import annotations

import lightning as L


def writes_step_logs(trainer: L.Trainer) -> bool:
    """Lightning's own rule (its logger connector's `should_update_logs`), asked from inside
    `training_step`: the step about to finish is counted from 1, and a stopping run writes."""
    every = trainer.log_every_n_steps
    return every > 0 and ((trainer.global_step + 1) % every == 0 or trainer.should_stop)
