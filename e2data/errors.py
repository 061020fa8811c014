"""User-facing errors: each carries one line that names what and where; the CLI prints it without a traceback."""


class E2DataError(Exception):
    """A user mistake or bad input (bad path, unknown name, malformed file). Printed as one line."""


class EpisodeError(E2DataError):
    """One episode cannot be converted or fails a check. The run reports it and skips the episode
    (or stops under ``--strict``)."""

    def __init__(self, episode: str, field: str, expected: str):
        self.episode, self.field, self.expected = episode, field, expected
        super().__init__(f"episode {episode}: {field}: {expected}")


class Dropped(EpisodeError):
    """An episode deliberately not kept by the source's own rule (e.g. a LIBERO demo that fails or drifts on
    replay). Reported with its reason; not a failure of the run, even under ``--strict``."""
