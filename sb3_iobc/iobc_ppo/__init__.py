from sb3_iobc.iobc_ppo.iobc_ppo import IOBCRecurrentPPO
from sb3_iobc.iobc_ppo.policies import AutoregressiveLstmPolicy, CnnLstmPolicy, MlpLstmPolicy, MultiInputLstmPolicy

__all__ = ["AutoregressiveLstmPolicy", "CnnLstmPolicy", "IOBCRecurrentPPO", "MlpLstmPolicy", "MultiInputLstmPolicy"]
