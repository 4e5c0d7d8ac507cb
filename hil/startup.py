"""What every `hil` process sets up before anything imports python-can or numpy (imported first by hil/cli.py, the
analysis benchmark's child processes and the SocketCAN suite's conftest).

- `import can` pulls in python-can's optional MF4 support, and with it asammdf, pandas and sympy: 1 s of start-up
  here, ~25 s in the emulated VM, for every plant and TCU process. Nothing logs MF4 through python-can
  (hil.traces.export imports asammdf itself, and undoes this), so python-can is told it is not installed.
- numpy's OpenBLAS keeps a worker thread per core spinning after each call (one np.polyfit at start-up): on a
  2-core machine that is the other node's core. The models make no large linear-algebra calls.
"""

import os
import sys

sys.modules.setdefault("asammdf", None)  # type: ignore[arg-type]
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
