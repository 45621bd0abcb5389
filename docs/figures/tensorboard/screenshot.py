"""Screenshot a TensorBoard page with Qt WebEngine (Chromium), headless, for the README's figures.

Needs PySide6 (not a dependency of the project; e.g. in its own virtual environment: ``pip install
PySide6``) and a running server (``tensorboard --logdir RUN --port 6006``):

    QT_QPA_PLATFORM=offscreen QTWEBENGINE_CHROMIUM_FLAGS="--no-sandbox --disable-gpu" \\
        python docs/figures/tensorboard/screenshot.py "http://localhost:6006/#hparams" hparams.png --width 2000

The page is grabbed after ``--wait`` seconds (TensorBoard loads its dashboards lazily).
"""

import argparse
import sys

from PySide6.QtCore import QSize, QTimer, QUrl
from PySide6.QtWebEngineWidgets import QWebEngineView
from PySide6.QtWidgets import QApplication


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("url")
    ap.add_argument("out")
    ap.add_argument("--wait", type=float, default=20.0)
    ap.add_argument("--width", type=int, default=1400)
    ap.add_argument("--height", type=int, default=900)
    args = ap.parse_args()
    app = QApplication(sys.argv[:1])
    view = QWebEngineView()
    view.resize(QSize(args.width, args.height))
    view.load(QUrl(args.url))
    view.show()

    def grab() -> None:
        if not view.grab().save(args.out):
            sys.exit(f"error: could not write {args.out}")
        app.quit()

    QTimer.singleShot(int(args.wait * 1000), grab)
    app.exec()


if __name__ == "__main__":
    main()
