"""The package's names (protocol/__init__.py): the lazy ones are the client's and session's __all__."""

from __future__ import annotations

import sonar_proposals.protocol as P


def test_lazy_names_are_the_modules_own_exports():
    from sonar_proposals.protocol import client, session

    assert P._LAZY == {".client": tuple(client.__all__), ".session": tuple(session.__all__)}
    assert P.client is client and P.session is session


def test_every_exported_name_resolves_once():
    assert len(P.__all__) == len(set(P.__all__))
    for name in P.__all__:
        assert getattr(P, name) is not None, name
    assert P.ProposalSubscriber is P.client.ProposalSubscriber and P.open_session is P.session.open_session
    assert set(P.__all__) <= set(dir(P))
