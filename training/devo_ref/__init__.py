"""PyTorch reference of the DEVO network (eVONet) for sdevo's parity fixtures.

Written from spec/network.md with DEVO's state-dict key names; no code copied from DEVO/DPVO.
"""
