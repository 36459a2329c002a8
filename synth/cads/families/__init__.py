"""Family modules; importing this package registers every family in ``FAMILIES``."""

from synth.cads.families import (  # noqa: F401  (imported for their registrations)
    appliances,
    containers,
    lamps,
    rooms,
    seating,
    storage,
    tables,
)
