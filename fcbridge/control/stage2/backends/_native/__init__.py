"""Compiled helpers of fcbridge.control: C sources built at install into plain shared libraries loaded with ctypes."""
