"""The ``study`` command line."""
