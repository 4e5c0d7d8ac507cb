# As in every `hil` process (hil/startup.py): python-can's optional MF4 support would import asammdf, pandas and
# sympy when the suite imports `can`, ~25 s in the emulated VM; nothing here logs MF4 through python-can.
import hil.startup  # noqa: F401
