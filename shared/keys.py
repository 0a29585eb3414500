"""The zenoh key layout of DESIGN.md section 3, as functions of a namespace.

Every key starts with the namespace (``knot`` by default, ``KNOTLAB_NS`` to change), so parallel
stacks never hear each other. Build keys here, never as string literals elsewhere.
"""

from __future__ import annotations

from dataclasses import dataclass

SERVICE_KINDS = ("sim", "policy", "recorder", "api")
TRIAL_TOPICS = ("obs", "cmd", "state", "policy", "event", "result")


def _check_part(part: str, what: str) -> str:
    if not part or any(c in part for c in "/*$?#"):
        raise ValueError(f"{what} must be a non-empty key chunk without '/', '*', '$', '?', '#': {part!r}")
    return part


@dataclass(frozen=True)
class Keys:
    """Key builder for one namespace."""

    ns: str = "knot"

    # services
    def service(self, kind: str, sid: str) -> str:
        """Liveliness token of a service instance."""
        return f"{self.ns}/svc/{_check_part(kind, 'kind')}/{_check_part(sid, 'id')}"

    def service_info(self, kind: str, sid: str) -> str:
        """Queryable answering a service's version, model, capacity and load."""
        return self.service(kind, sid) + "/info"

    def services(self, kind: str | None = None) -> str:
        """Selector for the liveliness tokens of every service (of one ``kind``)."""
        return f"{self.ns}/svc/{kind}/*" if kind else f"{self.ns}/svc/*/*"

    def parse_service(self, key: str) -> tuple[str, str] | None:
        """``(kind, id)`` of a liveliness token key, or None when ``key`` is not one."""
        prefix = f"{self.ns}/svc/"
        if not key.startswith(prefix):
            return None
        parts = key[len(prefix) :].split("/")
        return (parts[0], parts[1]) if len(parts) == 2 else None

    # sim and policy control
    def sim_start(self, sid: str) -> str:
        return f"{self.ns}/sim/{_check_part(sid, 'sim id')}/start"

    def policy_open(self, pid: str) -> str:
        return f"{self.ns}/policy/{_check_part(pid, 'policy id')}/open"

    def policy_close(self, pid: str) -> str:
        return f"{self.ns}/policy/{_check_part(pid, 'policy id')}/close"

    # the recorder's episodes
    def recorder_episode(self, rid: str) -> str:
        """Queryable of one recorder: ``{"trial_id": ...}`` -> the trial's episode file and whether it is closed."""
        return f"{self.ns}/recorder/{_check_part(rid, 'recorder id')}/episode"

    def recorder_episodes(self) -> str:
        """Selector reaching the episode queryable of every recorder."""
        return f"{self.ns}/recorder/*/episode"

    # per-trial streams
    def trial(self, tid: str, topic: str) -> str:
        """The key of one of a trial's streams (``obs``, ``cmd``, ``state``, ...)."""
        if topic not in TRIAL_TOPICS:
            raise ValueError(f"topic must be one of {TRIAL_TOPICS}: {topic!r}")
        return f"{self.ns}/trial/{_check_part(tid, 'trial id')}/{topic}"

    def all_trials(self, topic: str = "*") -> str:
        """Selector for one topic (or all) of every trial."""
        return f"{self.ns}/trial/*/{topic}" if topic != "**" else f"{self.ns}/trial/**"

    def parse_trial(self, key: str) -> tuple[str, str] | None:
        """``(trial_id, topic)`` of a trial key, or None."""
        prefix = f"{self.ns}/trial/"
        if not key.startswith(prefix):
            return None
        parts = key[len(prefix) :].split("/")
        return (parts[0], parts[1]) if len(parts) == 2 and parts[1] in TRIAL_TOPICS else None
