"""Every reference reply of every task passes synthesis's checks on ``pcf run``'s probe states.

With ``--model replay`` the reference replies are the candidates of ``pcf run``; one that
synthesis rejects (degenerate on the probe states, or failing the smoke test) is a
candidate lost. The probe states are those ``pcf run`` draws with its default settings
(``program.probe_episodes`` rollouts of ``program.probe_steps`` random steps from the
default seed), and the replies go through :func:`synthesize` itself: extraction, the
checker, the sandboxed smoke test in a worker and the degenerate rule. The 16 tasks take
about 20 s on one core.
"""

import pytest
from pcf_minigrid import domain

from pcframework.llm import ReplayClient
from pcframework.program.synthesize import synthesize
from pcframework.testing.stages import probe_states

TASKS = domain.tasks()


@pytest.mark.parametrize("task", TASKS, ids=[t.id for t in TASKS])
def test_every_reference_reply_passes_synthesis(task):
    replies = domain.reference_replies(task)
    assert len(replies) >= 4
    candidates = synthesize(
        task,
        domain,
        ReplayClient([r.text for r in replies]),
        samples=len(replies),
        repair_attempts=0,
        probe_states=probe_states(domain, task),
    )
    rejected = [
        f"{reply.note}: {cand.error}"
        for reply, cand in zip(replies, candidates, strict=True)
        if cand.status != "ok"
    ]
    assert not rejected, "\n".join(rejected)
