# On PYTHONPATH for `cantools monitor` in the SocketCAN suite: python-can imports asammdf (and with it pandas
# and sympy) for its optional MF4 support, ~25 s of start-up in the emulated VM; this tells it MF4 is absent.
raise ImportError("asammdf left out of the SocketCAN suite's cantools monitor")
