import sys

# As in hil/cli.py: python-can's optional MF4 support would import asammdf, pandas and sympy when the suite
# imports `can`, ~25 s in the emulated VM; nothing here logs MF4 through python-can.
sys.modules.setdefault("asammdf", None)  # type: ignore[arg-type]
