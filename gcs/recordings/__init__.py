"""Recordings (.tlog) and the reports made from them."""
