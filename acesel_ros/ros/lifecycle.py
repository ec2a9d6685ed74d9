"""Small additions to rclpy.lifecycle.LifecycleNode that the localizer node needs.

- `current_state(node)`: the state machine's (id, label); rclpy has no public getter.
- `refuse_unavailable_transitions(node, log)`: rclpy's `change_state` service raises inside the
  executor when asked for a transition that the current state does not have (e.g. `activate`
  while unconfigured), which ends `spin()` and with it the node. This wraps the service
  callback so that such a request is answered success=false with one logged line instead.
"""
from __future__ import annotations

from typing import Callable

from lifecycle_msgs.msg import State

PRIMARY = {State.PRIMARY_STATE_UNCONFIGURED: "unconfigured",
           State.PRIMARY_STATE_INACTIVE: "inactive",
           State.PRIMARY_STATE_ACTIVE: "active",
           State.PRIMARY_STATE_FINALIZED: "finalized"}


def current_state(node) -> tuple[int, str]:
    state_id, label = node._state_machine.current_state  # noqa: SLF001 - no public getter
    return int(state_id), str(label)


def available_transitions(node) -> list[tuple[int, str]]:
    """(id, label) of the transitions the current state offers."""
    return [(int(t[0]), str(t[1])) for t in node._state_machine.available_transitions]  # noqa: SLF001


def refuse_unavailable_transitions(node, log: Callable[[str], None]) -> None:
    service = node._service_change_state  # noqa: SLF001 - rclpy keeps it private
    delegate = service.callback

    def change_state(request, response):
        available = available_transitions(node)
        label = request.transition.label
        ok = (any(lbl == label for _, lbl in available) if label
              else any(tid == request.transition.id for tid, _ in available))
        if not ok:
            wanted = label or f"id {request.transition.id}"
            log(f"refused lifecycle transition {wanted!r}: not available in state "
                f"'{current_state(node)[1]}' (available: "
                f"{', '.join(lbl for _, lbl in available) or 'none'})")
            response.success = False
            return response
        return delegate(request, response)

    service.callback = change_state
