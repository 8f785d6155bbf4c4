"""A Foxglove layout for one sonar, made with foxglove-sdk's ``foxglove.layouts`` (its layout format, version 1).

    python -m sonar_proposals.view.layout [SONAR] [--prefix sonar] > docs/foxglove-layout.json

An Image panel on ``/sonar/<id>/image`` with ``/sonar/<id>/proposals`` drawn over it (synchronised by
timestamp), and beside it the frame's ``geometry`` and the latest proposals' metadata (seq, model,
count) as raw messages. docs/foxglove-layout.json is this for the demo's sonar (a test keeps it so).
"""

from __future__ import annotations

import argparse

from ..protocol import keys


def layout_json(sonar: str = "demo", prefix: str = keys.DEFAULT_PREFIX) -> str:
    import foxglove.layouts as fl

    base = f"/{prefix}/{sonar}"
    image = fl.ImagePanel(
        title=f"{sonar}: fan and proposals",
        config=fl.ImageConfig(
            image_mode=fl.ImageModeConfig(
                image_topic=f"{base}/image",
                annotations={f"{base}/proposals": fl.ImageAnnotationSettings(visible=True)},
                synchronize=True,
            )
        ),
    )
    side = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(
                content=fl.RawMessagesPanel(config=fl.RawMessagesConfig(topic_path=f"{base}/geometry"))
            ),
            fl.SplitItem(
                content=fl.RawMessagesPanel(
                    config=fl.RawMessagesConfig(topic_path=f"{base}/proposals.metadata")
                )
            ),
        ],
    )
    content = fl.SplitContainer(
        direction="row", items=[fl.SplitItem(proportion=3, content=image), fl.SplitItem(content=side)]
    )
    return fl.Layout(content=content).to_json()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m sonar_proposals.view.layout", description=__doc__.splitlines()[0]
    )
    p.add_argument("sonar", nargs="?", default="demo", help="the sonar id (default demo)")
    p.add_argument("--prefix", default=keys.DEFAULT_PREFIX, help="key prefix (default sonar)")
    a = p.parse_args(argv)
    print(layout_json(a.sonar, a.prefix))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
