"""The files of each kind of folder the commands write, named once: their writers and ``fibercouple serve`` use these.

| folder | written by | its files |
|---|---|---|
| a run | ``train`` | :data:`CONFIG`, :data:`MANIFEST`, :data:`HYPERPARAMETERS`, :data:`STEPLOG`, ``checkpoints/`` |
| episodes | ``align --out``, ``rollout --out`` | :data:`CONFIG`, :data:`STEPLOG` |
| a hold session | ``hold`` | :data:`CONFIG`, :data:`HOLD_LOG`, :data:`HOLD_SETTINGS`, :data:`HOLD_STATUS`, |
| | | :data:`HOLD_SUMMARY` |
| a study | ``study run`` | :data:`STUDY`, ``runs/<name>/`` each with :data:`STUDY_RUN` |
| a commissioning | ``commission`` | :data:`COMMISSION` |

Every folder a command is writing holds its :data:`LOCK` (the holder's PID) while it runs.
"""

from __future__ import annotations

CONFIG = "config.toml"
MANIFEST = "manifest.json"
HYPERPARAMETERS = "hyperparameters.json"
STEPLOG = "steps.sqlite"
HOLD_LOG = "hold.sqlite"
HOLD_SETTINGS = "settings.json"
HOLD_SUMMARY = "summary.json"
#: What a running hold is doing now (state, counters, travel, last alert), rewritten as it goes.
HOLD_STATUS = "status.json"
STUDY = "study.toml"
STUDY_RUN = "study_run.json"
COMMISSION = "commission.json"
LOCK = ".lock"
