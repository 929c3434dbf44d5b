from sb3_iobc.iobc_ff.iobc_ff import IOBCA2C, IOBCPPO, IOBCMaskablePPO

__all__ = ["IOBCA2C", "IOBCPPO", "IOBCMaskablePPO"]
