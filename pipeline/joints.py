"""Which joints of a recording are compared: one rule for recognition, alignment and comparison.

Public API
----------
- :func:`body_roots` : the joints that carry the whole body's place and heading, not a pose.
- :func:`rotating_joints` : a recording's joints with rotation channels, body roots left out.
- :func:`compared_joints` : the joints several recordings are compared on.

The rule
--------
A joint is compared when it has rotation channels in every recording, is not a body root of
any of them, and (without an explicit list) belongs to the first recording. A body root is a
root joint, plus the only child of a root whose channels never change when that child carries
the translation: Bandai Namco files put a static ``joint_Root`` at the origin above ``Hips``,
and ``Hips`` then holds the body's heading, which is where the patient stands, not how. Joints
are matched by name, so the recordings may be different files of one skeleton family; when
they share fewer than half the first recording's rotating joints, they are of different
families and the comparison is refused.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from pipeline.errors import ParameterError
from pipeline.motion import Motion

__all__ = ["body_roots", "rotating_joints", "compared_joints", "pair_joints"]


def body_roots(motion: Motion) -> frozenset[str]:
    """Names of the joints of ``motion`` that carry the body's place and heading.

    Roots, plus a root's only child when the root's channels never change in this recording
    and the child has position channels (see the module docstring). Memoised on the Motion.
    """
    key = "body_roots"
    if key in motion._cache:
        return motion._cache[key]
    sk = motion.skeleton
    out = set()
    for i, j in enumerate(sk.joints):
        if j.parent >= 0:
            continue
        out.add(j.name)
        kids = [k for k, c in enumerate(sk.joints) if c.parent == i]
        cols = list(range(j.channel_start, j.channel_start + len(j.channels)))
        static = not cols or motion.n_frames == 0 or float(np.ptp(motion.values[:, cols], axis=0).max()) < 1e-9
        if static and len(kids) == 1 and sk.joints[kids[0]].has_position:
            out.add(sk.joints[kids[0]].name)
    result = frozenset(out)
    motion._cache[key] = result
    return result


def rotating_joints(motion: Motion) -> tuple[str, ...]:
    """Joints of ``motion`` with rotation channels that are not body roots, in file order."""
    roots = body_roots(motion)
    return tuple(j.name for j in motion.skeleton.joints if j.has_rotation and j.name not in roots)


def pair_joints(template: Motion, session: Motion | None = None, joints: Iterable[str] | None = None) -> tuple[str, ...]:
    """The joints a session is compared with its template on (:func:`compared_joints` of the two,
    in the template's order): one rule for the alignment, the deviations and the range of
    motion."""
    return compared_joints(template, session, joints=joints, roles=("template", "session"))


def _rotates(motion: Motion, name: str) -> bool:
    sk = motion.skeleton
    return name in sk and sk.joints[sk.index(name)].has_rotation


def compared_joints(*motions: Motion, joints: Iterable[str] | None = None, roles: tuple[str, ...] = ()) -> tuple[str, ...]:
    """The joints ``motions`` are compared on, in the first recording's order.

    Parameters
    ----------
    *motions : Motion
        At least one recording; the first decides the order (a template, or the session).
    joints : iterable of str, optional
        An explicit list: every name must exist in every recording.
    roles : tuple of str, optional
        What each recording is (``("session", "template")``), for the error messages.

    Returns
    -------
    tuple of str

    Raises
    ------
    ParameterError
        A named joint missing from a recording, an empty list, or recordings of different
        skeleton families ("mismatched skeletons").
    """
    motions = tuple(m for m in motions if m is not None)
    if not motions:
        raise ParameterError("compared_joints needs at least one recording")
    if joints is not None:
        joints = (joints,) if isinstance(joints, str) else tuple(joints)
        if not joints:
            raise ParameterError("joints=(), must name at least one joint")
        for name in joints:
            for k, m in enumerate(motions):
                if name not in m.skeleton:
                    role = f"the {roles[k]}'s skeleton" if k < len(roles) else m.source
                    raise ParameterError(f"joint {name!r} is not in {role} ({m.source}); joints are {m.skeleton.names}")
        return joints
    roots = frozenset().union(*(body_roots(m) for m in motions))
    first = rotating_joints(motions[0])
    out = tuple(n for n in first if n not in roots and all(_rotates(m, n) for m in motions[1:]))
    if not out or len(out) < max(1, len(first) // 2):
        other = next((m for m in motions[1:] if any(not _rotates(m, n) for n in first)), motions[-1])
        raise ParameterError(
            f"mismatched skeletons: {other.source} shares {len(out)} of the {len(first)} rotating joints of "
            f"{motions[0].source}; compare recordings of one skeleton family (keep one skeleton family per "
            "library, or name the joints)"
        )
    return out
