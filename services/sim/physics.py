"""Physics settings for the knotlab world: one typed, frozen config and the call that applies it.

The defaults are the ones measured in `scripts/rope_experiments.py` and written down in `docs/rope.md`
(why each value, and the command that produced each number).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

import pybullet as p


@dataclass(frozen=True)
class PhysicsSettings:
    """Time step, substeps, solver iterations and gravity for one pybullet client.

    `time_step_s` is the time one `stepSimulation()` call advances; it is split into `substeps`
    internal steps of `time_step_s / substeps` each. External forces and torques applied before a
    call (the rope's bending torques) act during every substep of that call.
    """

    # 1/240 s per call, 4 substeps of 1.04 ms: the effective step the rope needs (an overhand on
    # 10 g links tugged at 10 N: kept 3/3 with 4 substeps, 0/3 with 2), while the bending torques
    # are computed once per call, so the rope's Python cost is paid at 240 Hz, not 960 Hz.
    time_step_s: float = 1.0 / 240.0
    substeps: int = 4
    # 20 iterations: the overhand kept 3/3 under a 10 N tug (80 links); 10 iterations 0/3 (the
    # joints stretch 7.8 mm and strands pull through); 50 cost 1.5x the time (docs/rope.md).
    solver_iterations: int = 20
    gravity_m_s2: tuple[float, float, float] = (0.0, 0.0, -9.81)
    # Same build + same steps -> bit-identical states: keep the broadphase pair order fixed.
    deterministic_overlapping_pairs: bool = True
    # Bullet's friction cone (True) or its pyramid approximation (False): the pyramid made the full
    # scene ~10% faster at ERP 0.2 and not at 0.3 (bench/sim.py --physics), and with it a slipped
    # overhand's bight no longer came out when its free end was pulled (tests/test_rope.py): the cone.
    cone_friction: bool = True
    # Error reduction of the non-contact constraints (the rope's joints, a grasp, the box tie) per
    # step: Bullet's 0.2 let the joints of the rope hung round the fingers open to 10.6-15.4% of
    # a segment in a 5 s hold (seeds 2, 0, 5); 0.3: 10.0, 9.9, 9.1%. 0.5 (8.0-8.4%) changed the rope
    # elsewhere: it slid off a hand holding still, a bow's bight stuck (tests). docs/rope.md.
    constraint_erp: float = 0.3
    # Passes over the non-contact constraints (the rope's joints and bending hinges, grasps) in
    # each solver iteration: with Bullet's 1 the 60-link rope's solver compliance under a steady
    # load exceeds its plastic set and a clamped 10 cm end creeps down 7.7 cm; 2 holds it at
    # 0.1-0.2 cm and settles a pushed 30 cm tail to 0.5 cm (docs/rope.md, "How the settings were
    # chosen"); each pass costs solver time (docs/benchmarks.md).
    non_contact_inner_iterations: int = 2
    # Contacts are kept (and solved, as speculative ones) while two shapes are closer than this.
    # Bullet's 0.02 m: 0.005 ran the full scene 1.78x real time instead of 1.55x but a dressed
    # bow core then let its loop's tail in, and 0.01 gained nothing and kept a bight from coming out
    # (docs/benchmarks.md).
    contact_breaking_threshold_m: float = 0.02

    def __post_init__(self) -> None:
        if not self.time_step_s > 0.0:
            raise ValueError(f"time_step_s must be > 0, got {self.time_step_s}")
        if self.substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {self.substeps}")
        if not 0.0 < self.constraint_erp <= 1.0:
            raise ValueError(f"constraint_erp must be in (0, 1], got {self.constraint_erp}")
        if not self.contact_breaking_threshold_m > 0.0:
            raise ValueError(
                f"contact_breaking_threshold_m must be > 0, got {self.contact_breaking_threshold_m}"
            )
        if self.non_contact_inner_iterations < 1:
            raise ValueError(
                f"non_contact_inner_iterations must be >= 1, got {self.non_contact_inner_iterations}"
            )
        if self.solver_iterations < 1:
            raise ValueError(f"solver_iterations must be >= 1, got {self.solver_iterations}")

    @property
    def effective_step_s(self) -> float:
        """The internal integration step (s): what stability depends on."""
        return self.time_step_s / self.substeps

    def as_dict(self) -> dict[str, object]:
        """Plain dict, for logging and for saving beside an artifact."""
        return asdict(self)

    def overridden(self, assignments: list[str]) -> PhysicsSettings:
        """A copy with ``FIELD=VALUE`` assignments applied (benchmarks and probes compare settings);
        an unknown field or a value of the wrong kind raises ValueError naming it."""
        kinds = {f.name: f.type for f in fields(self)}
        changes: dict[str, object] = {}
        for text in assignments:
            name, sep, value = text.partition("=")
            if not sep or name not in kinds or kinds[name] not in ("bool", "int", "float"):
                settable = sorted(n for n, k in kinds.items() if k in ("bool", "int", "float"))
                raise ValueError(f"physics setting {text!r}: want FIELD=VALUE with FIELD one of {settable}")
            if kinds[name] == "bool":
                if value.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(f"physics setting {text!r}: {name} takes true or false")
                changes[name] = value.lower() in ("true", "1")
            else:
                try:
                    changes[name] = int(value) if kinds[name] == "int" else float(value)
                except ValueError:
                    raise ValueError(f"physics setting {text!r}: {name} takes a number") from None
        return replace(self, **changes)


def apply(client_id: int, settings: PhysicsSettings) -> None:
    """Apply `settings` to the pybullet client `client_id` (call after connect or resetSimulation)."""
    p.setPhysicsEngineParameter(
        fixedTimeStep=settings.time_step_s,
        numSubSteps=settings.substeps,
        numSolverIterations=settings.solver_iterations,
        numNonContactInnerIterations=settings.non_contact_inner_iterations,
        deterministicOverlappingPairs=int(settings.deterministic_overlapping_pairs),
        enableConeFriction=int(settings.cone_friction),
        erp=settings.constraint_erp,
        contactBreakingThreshold=settings.contact_breaking_threshold_m,
        physicsClientId=client_id,
    )
    p.setGravity(*settings.gravity_m_s2, physicsClientId=client_id)
