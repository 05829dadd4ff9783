"""Experiments as pure functions returning data: no plotting or file I/O inside."""
