"""The CAN contract: dct.dbc (shipped with the package so an installed `hil` finds it)."""
