"""Helpers of the report tests: read the report's HTML back as text tables and sections."""

from __future__ import annotations

from html.parser import HTMLParser
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LOGS = REPO / "logs"


class ReportParser(HTMLParser):
    """Collects tables by id (rows of cell texts), h2/h3 texts, ids and image sources."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.tables: dict[str, dict] = {}
        self.h2: list[str] = []
        self.h3: list[str] = []
        self.ids: list[str] = []
        self.images: list[str] = []
        self.scripts = 0
        self.links: list[str] = []
        self._table: dict | None = None
        self._row: list | None = None
        self._cell: list | None = None
        self._cell_class = ""
        self._heading: tuple[str, list] | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.append(a["id"])
        if tag == "table":
            self._table = {"id": a.get("id"), "header": [], "rows": [], "classes": []}
        elif tag == "tr" and self._table is not None:
            self._row, self._classes = [], []
        elif tag in ("td", "th") and self._row is not None:
            self._cell, self._cell_class = [], a.get("class", "")
        elif tag in ("h2", "h3"):
            self._heading = (tag, [])
        elif tag == "img":
            self.images.append(a.get("src", ""))
        elif tag == "script":
            self.scripts += 1
        elif tag in ("a", "link"):
            self.links.append(a.get("href", ""))

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row.append("".join(self._cell).strip())
            self._classes.append(self._cell_class)
            self._cell = None
        elif tag == "tr" and self._row is not None:
            if self._table is not None:
                if not self._table["header"] and not self._table["rows"] and self._is_header:
                    self._table["header"] = self._row
                else:
                    self._table["rows"].append(self._row)
                    self._table["classes"].append(self._classes)
            self._row = None
        elif tag == "table" and self._table is not None:
            if self._table["id"]:
                self.tables[self._table["id"]] = self._table
            self._table = None
        elif tag in ("h2", "h3") and self._heading is not None:
            (self.h2 if tag == "h2" else self.h3).append("".join(self._heading[1]).strip())
            self._heading = None

    _is_header = True

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)
        if self._heading is not None:
            self._heading[1].append(data)


def parse_report(path: Path) -> ReportParser:
    p = ReportParser()
    p.feed(Path(path).read_text(encoding="utf-8"))
    return p


def table_dicts(t: dict) -> list[dict[str, str]]:
    """A parsed table's rows as dicts keyed by the header (repeated headers numbered)."""
    keys, seen = [], {}
    for h in t["header"]:
        seen[h] = seen.get(h, 0) + 1
        keys.append(h if seen[h] == 1 else f"{h} {seen[h]}")
    return [dict(zip(keys, r)) for r in t["rows"]]


def num(text: str) -> float | None:
    """A cell's number (None for '-')."""
    return None if text.strip() == "-" else float(text)


CHROMIUM = "/usr/bin/chromium"


def chromium_render(html: Path, profile: Path, timeout_s: float = 60.0) -> dict:
    """Open a page in headless Chromium and report what a reader's browser would see.

    Talks the DevTools protocol over ``--remote-debugging-pipe`` (NUL-terminated JSON on
    file descriptors 3 and 4, no websocket needed): enables Runtime, Log, Network and
    Page on a new tab, navigates to the file, collects until the load event (then
    0.5 s more) every uncaught exception, console error, log entry of level error,
    failed load and request that leaves the machine, and evaluates a summary of the
    rendered page (images decoded, tables, headings, body height).

    Returns
    -------
    dict
        ``errors`` (list of str), ``requests`` (URLs other than file:, data:, about:),
        ``page`` (the evaluated summary).
    """
    import json
    import os
    import select
    import subprocess
    import time

    to_child_r, to_child_w = os.pipe()
    from_child_r, from_child_w = os.pipe()

    def child_fds() -> None:  # the pipe ends become fds 3 (commands) and 4 (replies)
        os.dup2(to_child_r, 3)
        os.dup2(from_child_w, 4)

    args = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
            "--disable-component-update", "--disable-sync", "--no-first-run", "--no-default-browser-check",
            f"--user-data-dir={profile}", "--remote-debugging-pipe", "about:blank"]
    proc = subprocess.Popen(args, preexec_fn=child_fds, close_fds=False, stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(to_child_r)
    os.close(from_child_w)
    buf = b""
    next_id = [0]
    events: list[dict] = []
    deadline = time.monotonic() + timeout_s

    def send(method: str, params: dict | None = None, session: str | None = None) -> int:
        next_id[0] += 1
        msg = {"id": next_id[0], "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(to_child_w, json.dumps(msg).encode() + b"\0")
        return next_id[0]

    def read_until(pred, until: float) -> dict | None:
        nonlocal buf
        while True:
            while b"\0" in buf:
                raw, buf = buf.split(b"\0", 1)
                msg = json.loads(raw)
                if "method" in msg:
                    events.append(msg)
                if pred(msg):
                    return msg
            left = min(until, deadline) - time.monotonic()
            if left <= 0:
                return None
            ready, _, _ = select.select([from_child_r], [], [], left)
            if ready:
                chunk = os.read(from_child_r, 1 << 16)
                if not chunk:
                    raise RuntimeError("chromium closed the DevTools pipe")
                buf += chunk

    def call(method: str, params: dict | None = None, session: str | None = None) -> dict:
        i = send(method, params, session)
        reply = read_until(lambda m: m.get("id") == i, deadline)
        if reply is None:
            raise TimeoutError(f"no reply to {method}")
        if "error" in reply:
            raise RuntimeError(f"{method}: {reply['error']}")
        return reply.get("result", {})

    try:
        target = call("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Runtime", "Log", "Network", "Page"):
            call(f"{domain}.enable", session=session)
        call("Page.navigate", {"url": html.resolve().as_uri()}, session=session)
        loaded = read_until(lambda m: m.get("method") == "Page.loadEventFired" and m.get("sessionId") == session,
                            deadline)
        if loaded is None:
            raise TimeoutError("the page did not finish loading")
        read_until(lambda m: False, time.monotonic() + 0.5)  # late console messages
        expr = ("JSON.stringify({images: document.images.length, broken: Array.from(document.images).filter("
                "i => !i.complete || i.naturalWidth === 0).length, tables: document.querySelectorAll('table').length,"
                " h2: Array.from(document.querySelectorAll('h2')).map(h => h.textContent),"
                " height: document.body.scrollHeight, title: document.title})")
        res = call("Runtime.evaluate", {"expression": expr, "returnByValue": True}, session=session)
        page = json.loads(res["result"]["value"])
        try:
            send("Browser.close")
        except OSError:
            pass
    finally:
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        os.close(to_child_w)
        os.close(from_child_r)
    errors, requests = [], []
    for e in events:
        m, p = e["method"], e.get("params", {})
        if m == "Runtime.exceptionThrown":
            d = p["exceptionDetails"]
            errors.append(f"exception: {d.get('text')} {(d.get('exception') or {}).get('description', '')}".strip())
        elif m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            errors.append(f"console.{p['type']}: {[a.get('value') for a in p.get('args', [])]}")
        elif m == "Log.entryAdded" and p["entry"].get("level") == "error":
            errors.append(f"log: {p['entry'].get('text')} ({p['entry'].get('url')})")
        elif m == "Network.loadingFailed":
            errors.append(f"load failed: {p.get('errorText')}")
        elif m == "Network.requestWillBeSent":
            url = p["request"]["url"]
            if not url.startswith(("file:", "data:", "about:")):
                requests.append(url)
    return {"errors": errors, "requests": requests, "page": page}
