"""The command line's bad-input exception, in a module of its own so that it is one class whether
``backend.cli`` runs as the ``genulab`` script or as ``python -m backend.cli`` (``__main__``)."""


class CliInputError(Exception):
    """Raised by a subcommand for bad user input; printed as one line, exit code 2."""
