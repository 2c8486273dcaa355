"""Errors that mean "the input is wrong", shown to the user as one line and exit code 2."""


class HannesError(Exception):
    """Base of every error caused by bad input rather than a bug; the CLI prints it and exits 2."""


class InvalidStoreError(HannesError):
    """A dataset store fails validation; carries every problem found, one message each."""

    def __init__(self, path: str, problems: list[str]):
        self.path = path
        self.problems = problems
        listing = "\n".join(f"  - {p}" for p in problems)
        super().__init__(f"{path} is not a valid dataset store:\n{listing}")


class RawDemoError(HannesError):
    """A raw demonstration cannot be used; the message is the one-line reason."""
