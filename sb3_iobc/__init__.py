"""sb3-iobc: Curriculum Interleaved Online Behavior Cloning (IOBC) for Stable-Baselines3.

from sb3_iobc import IOBCRecurrentPPO, BetaScheduleCallback, CurriculumCallback
"""

from sb3_iobc.callbacks import BetaScheduleCallback, CurriculumCallback
from sb3_iobc.iobc_ppo import AutoregressiveLstmPolicy, IOBCRecurrentPPO
from sb3_iobc.version import __version__

__all__ = ["AutoregressiveLstmPolicy", "BetaScheduleCallback", "CurriculumCallback", "IOBCRecurrentPPO", "__version__"]
