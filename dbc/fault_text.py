"""The grammar of fault texts, WHAT:WHICH@T0[-T1][=VALUE]: the plant's --fault (KIND:TARGET) and the bus layer's
--bus-fault (MESSAGE:ACTION) alike. Here, beside the contract, because dbc/ is the one package that every layer
(plant/, tcu_stub/, hil/) may import.
"""

from __future__ import annotations


def split_fault_text(text: str) -> tuple[str, str, str, str, str]:
    """WHAT:WHICH@T0[-T1][=VALUE] -> its five parts ('' where absent); ValueError without WHAT, WHICH or T0.
    The grammar of --fault (KIND:TARGET) and --bus-fault (MESSAGE:ACTION) alike."""
    head, _, value = text.partition("=")
    where, _, when = head.partition("@")
    what, _, which = where.partition(":")
    t0, _, t1 = when.partition("-")
    if not (what and which and t0):
        raise ValueError(text)
    return what, which, t0, t1, value
