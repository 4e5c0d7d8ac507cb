"""One module per `hil` subcommand: its arguments (`register`) and what it does. Heavy imports stay inside the
functions, so that `hil tcu` starts without numpy or the plant."""
