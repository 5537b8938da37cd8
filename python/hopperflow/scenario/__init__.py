"""The scenario: everything a hopper run needs, typed, documented, validated, defaulted to the paper.

Landry & Grest, "Jamming in granular hopper flow", Simulation Method: a cylinder of radius
R = 10 d over a cone from R down to the aperture r_f over z_f = 50 d, total height 160 d, periodic
in z; N = 40000 monodisperse grains of diameter d poured with the aperture at r_f = d and a plate
at the bottom; Hertz-history law with k_n = 2e5 mg/d, k_t = 2/7 k_n, gamma_n = 50/tau,
gamma_t = 0, mu = mu_wall = 0.5, dt = 1e-4 tau.

Units are the paper's dimensionless ones: lengths in grain diameters d, masses in the mass m of a
grain of diameter d, time in tau = sqrt(d/g), forces in m g (g = 1 along -z).

A scenario is a tree of dataclasses, one per TOML table::

    [geometry]  [grains]  [law]  [numerics]  [protocol]  [output]

Load one with :meth:`Scenario.from_toml` (or :meth:`Scenario.loads`, :meth:`Scenario.from_dict`),
build or change one from Python (``Scenario()``, ``sc.updated({"geometry.r_f": 2.0})``, or set
attributes and call :meth:`Scenario.validate`), and write it back as run with
:meth:`Scenario.to_toml`. Every problem (unknown key, wrong type, value out of range, a
combination that cannot work) raises one :class:`hopperflow.ConfigError` naming the dotted field,
the value and what is allowed. :meth:`Scenario.derived` reports the quantities that follow from
the fields (funnel angle, contact time, steps per contact, LAMMPS parameters, pile height).

The field tables of ``docs/scenario.md`` are generated from this module's field metadata
(:func:`schema_markdown`).

The package's modules, each importing only those above it: :mod:`.base` (errors, field
metadata, coercion, TOML values), :mod:`.tables` (one dataclass per table, the derived
quantities, the schema's markdown) and :mod:`.core` (:class:`Scenario`).
"""


from hopperflow.scenario.base import (
    KEY_LATER_FIELDS,
    ConfigError,
    ScenarioError,
    hopperflow_version,
)
from hopperflow.scenario.core import (
    Scenario,
)
from hopperflow.scenario.tables import (
    HERTZ_TC,
    MIN_STEPS_PER_CONTACT,
    OUTPUT_FORMATS,
    PHI_POURED,
    PHI_RCP,
    SECTIONS,
    SNAPSHOT_PHASES,
    TOP_KEYS,
    Derived,
    Geometry,
    Grains,
    Law,
    Numerics,
    Output,
    Protocol,
    hertz_contact_time,
    hooke_contact_time,
    schema_markdown,
)

__all__ = [
    "HERTZ_TC",
    "KEY_LATER_FIELDS",
    "MIN_STEPS_PER_CONTACT",
    "OUTPUT_FORMATS",
    "PHI_POURED",
    "PHI_RCP",
    "SECTIONS",
    "SNAPSHOT_PHASES",
    "TOP_KEYS",
    "ConfigError",
    "Derived",
    "Geometry",
    "Grains",
    "Law",
    "Numerics",
    "Output",
    "Protocol",
    "Scenario",
    "ScenarioError",
    "hertz_contact_time",
    "hooke_contact_time",
    "hopperflow_version",
    "schema_markdown",
]
