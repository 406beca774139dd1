"""Serve a `.rrd` to a web browser: the file over plain HTTP, Rerun's web viewer beside it.

    python -m services.viz.serve RUN.rrd [--bind 127.0.0.1] [--port 9090] [--data-port 9877]

`make view` runs this on a machine without a display. The viewer page (`--port`) loads the
recording straight from the file server (`--data-port`) with an `http://` URL, so
`rerun --serve-web` starts no gRPC server: rerun 0.41's gRPC server, given a file, keeps a core
busy with no viewer connected, whatever its `--server-memory-limit` or `--expect-data-soon`.
The page fetches the file from the other port, so the file server allows any origin (CORS); it
serves only the one file. From another machine forward both ports, e.g.
`ssh -L 9090:127.0.0.1:9090 -L 9877:127.0.0.1:9877 HOST`. Ctrl-C stops both servers.
"""

from __future__ import annotations

import argparse
import contextlib
import http.server
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import urllib.parse
import urllib.request
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType

from services.runtime.config import REPO_ROOT

WEB_PORT = 9090
DATA_PORT = 9877


def rerun_exe() -> str:
    """The virtual environment's `rerun`, else the one on PATH."""
    venv = REPO_ROOT / ".venv" / "bin" / "rerun"
    return str(venv) if venv.exists() else (shutil.which("rerun") or "rerun")


def _handler(rrd: Path) -> type[http.server.BaseHTTPRequestHandler]:
    name = "/" + urllib.parse.quote(rrd.name)

    class OneFile(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            if self.path.split("?")[0] != name:
                self.send_error(404)
                return
            data = rrd.read_bytes()
            self.send_response(200)
            self.send_header("Content-Type", "application/octet-stream")
            self.send_header("Content-Length", str(len(data)))
            self.send_header("Access-Control-Allow-Origin", "*")
            self.end_headers()
            self.wfile.write(data)

        def log_message(self, format: str, *args: object) -> None:
            pass  # one line per fetch would only interleave with the user's prompt

    return OneFile


class Served:
    """The file server (a thread) and `rerun --serve-web URL` (a process); a context manager."""

    def __init__(
        self,
        rrd: str | Path,
        bind: str = "127.0.0.1",
        port: int = WEB_PORT,
        data_port: int = DATA_PORT,
    ) -> None:
        self.rrd = Path(rrd).resolve()
        if not self.rrd.is_file():
            raise FileNotFoundError(f"{self.rrd}: no such file")
        self.httpd = http.server.ThreadingHTTPServer((bind, data_port), _handler(self.rrd))
        self._thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self._thread.start()
        host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
        self.data_url = f"http://{host}:{self.httpd.server_address[1]}/" + urllib.parse.quote(
            self.rrd.name
        )
        self.port = port
        self.url = f"http://{host}:{port}/?url=" + urllib.parse.quote(self.data_url, safe="")
        self.proc = subprocess.Popen(
            [rerun_exe(), "--serve-web", "--bind", bind, "--web-viewer-port", str(port),
             self.data_url],
            start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip

    def wait_ready(self, timeout_s: float = 60.0) -> None:
        """Return once the viewer page answers; raise RuntimeError if rerun exits or is late."""
        end = time.monotonic() + timeout_s
        page = self.url.split("?")[0]
        while True:
            try:
                with urllib.request.urlopen(page, timeout=5) as r:
                    if r.status == 200:
                        return
            except OSError:
                pass
            if self.proc.poll() is not None:
                raise RuntimeError(f"rerun --serve-web exited with {self.proc.returncode}")
            if time.monotonic() > end:
                raise RuntimeError(f"the web viewer did not answer on {page} in {timeout_s} s")
            time.sleep(0.3)

    def close(self) -> None:
        # SIGKILL to the group: the `rerun` wrapper passes SIGTERM on, the binary ignores it.
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)
        self.httpd.shutdown()
        self.httpd.server_close()

    def __enter__(self) -> Served:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m services.viz.serve", description=__doc__.split("\n")[0]
    )
    p.add_argument("rrd", help="the .rrd to serve")
    p.add_argument("--bind", default="127.0.0.1", help="address of both servers")
    p.add_argument("--port", type=int, default=WEB_PORT, help="the viewer page's port")
    p.add_argument("--data-port", type=int, default=DATA_PORT, help="the file's port")
    args = p.parse_args(argv)
    try:
        served = Served(args.rrd, args.bind, args.port, args.data_port)
    except (OSError, RuntimeError) as exc:
        print(f"serve: error: {exc}", file=sys.stderr)
        return 1
    with served:
        try:
            served.wait_ready()
        except RuntimeError as exc:
            print(f"serve: error: {exc}", file=sys.stderr)
            return 1
        print(f"serving {served.rrd}\nopen {served.url}", flush=True)
        print(
            f"from another machine forward both ports first: "
            f"ssh -L {args.port}:127.0.0.1:{args.port} "
            f"-L {args.data_port}:127.0.0.1:{args.data_port} {os.uname().nodename}\n"
            "Ctrl-C stops it",
            flush=True,
        )
        with contextlib.suppress(KeyboardInterrupt):
            served.proc.wait()
    return 0


if __name__ == "__main__":
    sys.exit(main())
