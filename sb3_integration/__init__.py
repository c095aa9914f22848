"""Stable-Baselines3 integration: relabelling replay buffer, schedule-applying callback, method registry, DrQ.

Each module lists its public names in ``__all__``; exporting a module here is one line.
"""

from sb3_integration.bco import *  # noqa: F403
from sb3_integration.buffers import *  # noqa: F403
from sb3_integration.callback import *  # noqa: F403
from sb3_integration.drq import *  # noqa: F403
from sb3_integration.frame_buffer import *  # noqa: F403
from sb3_integration.gaifo import *  # noqa: F403
from sb3_integration.guards import *  # noqa: F403
from sb3_integration.hyperparams import *  # noqa: F403
from sb3_integration.methods import *  # noqa: F403
from sb3_integration.persistence import *  # noqa: F403
