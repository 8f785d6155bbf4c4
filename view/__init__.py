"""``sonar-view``: the proposals over the fan, live in a browser page and in Foxglove, and recorded to MCAP.

Extra ``[view]`` (foxglove-sdk, mcap, websockets). Modules: :mod:`.config` (ViewConfig = the flags),
:mod:`.pairing` (ProposalSet <-> frame), :mod:`.picture` (the page's image), :mod:`.page` (HTTP and the
page's WebSocket), :mod:`.foxglove` (channels and messages), :mod:`.record` (MCAP files, rotation),
:mod:`.cli` (the command).
"""
