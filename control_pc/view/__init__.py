"""The live view: a run streamed to a Rerun viewer and kept as ``view.rrd`` in its run folder.

``farm run ... --view`` and ``farm demo --view`` show the five fingertips' processed images, their
predicted and (in simulation) true forces, SSIM, the grasp frame's Delta F, the hand's position and
command, the arm's pose, and the trial and phase, on one timeline (``time``: the rig's clock, in
seconds). ``farm view RUN_FOLDER`` opens a run's recording later. Needs the optional extra
``.[view]`` (``rerun-sdk``); nothing here is imported without ``--view``.
"""

from control_pc.view.live import RunView, attach_run_view, view_modes
from control_pc.view.open import open_recording

__all__ = ["RunView", "attach_run_view", "open_recording", "view_modes"]
