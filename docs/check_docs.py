"""Checks the user's guide after `mdbook build`: every relative link and image of the built site
resolves to a file and its #anchor to an id there; every relative link of README.md and
docs/decisions/*.md resolves too (anchors into the guide's pages against the built ids); and
every code block whose info string has `runnable` (```sh,runnable) runs, offline, in a fresh
folder, with the workspace's debug binaries on PATH and `cargo run --release -p PKG --` read
as that debug binary (the same code, without a release build in the test run).

usage: check_docs.py ROOT BOOK_DIR      (exit 1 listing every failure)
"""

import html.parser
import os
import re
import subprocess
import sys
import tempfile
import time
import urllib.parse


class Page(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.ids, self.refs = set(), []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if a.get("id"):
            self.ids.add(a["id"])
        if tag == "a" and a.get("name"):
            self.ids.add(a["name"])
        for key in ("href", "src"):
            if a.get(key) and tag in ("a", "img"):
                self.refs.append(a[key])


def parse(path):
    page = Page()
    with open(path, encoding="utf-8") as f:
        page.feed(f.read())
    return page


def external(ref):
    return bool(re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", ref)) or ref.startswith("//")


def check_site(book):
    failures, pages = [], {}
    # print.html repeats every chapter with links rewritten for one page; 404.html is mdBook's.
    skip = {"print.html", "404.html", "toc.html"}
    for dirpath, _, files in os.walk(book):
        for name in files:
            if name.endswith(".html") and not (dirpath == book and name in skip):
                pages[os.path.join(dirpath, name)] = None
    for path in pages:
        pages[path] = parse(path)
    ids = {p: pg.ids for p, pg in pages.items()}
    for path, page in pages.items():
        for ref in page.refs:
            if external(ref):
                continue
            target, _, anchor = urllib.parse.unquote(ref).partition("#")
            file = os.path.normpath(os.path.join(os.path.dirname(path), target)) if target else path
            if os.path.isdir(file):
                file = os.path.join(file, "index.html")
            where = os.path.relpath(path, book)
            if not os.path.exists(file):
                failures.append(f"{where}: broken link {ref} (no {os.path.relpath(file, book)})")
            elif anchor and file.endswith(".html"):
                if file not in ids:
                    ids[file] = parse(file).ids
                if anchor not in ids[file]:
                    failures.append(f"{where}: broken anchor {ref}")
    return failures, ids


def markdown_links(path):
    text = re.sub(r"```.*?```", "", open(path, encoding="utf-8").read(), flags=re.S)
    return re.findall(r"\]\(([^)\s]+)\)", text)


def check_markdown(root, book, ids, files):
    failures = []
    src = os.path.join(root, "docs", "src")
    for md in files:
        for ref in markdown_links(md):
            if external(ref):
                continue
            target, _, anchor = ref.partition("#")
            file = os.path.normpath(os.path.join(os.path.dirname(md), target)) if target else md
            where = os.path.relpath(md, root)
            if not os.path.exists(file):
                failures.append(f"{where}: broken link {ref}")
                continue
            if anchor and file.startswith(src + os.sep) and file.endswith(".md"):
                built = os.path.join(book, os.path.relpath(file, src)[:-3] + ".html")
                if anchor not in ids.get(built, set()):
                    failures.append(f"{where}: broken anchor {ref} (not an id of {os.path.relpath(built, book)})")
    return failures


def runnable_blocks(path):
    blocks, lines = [], open(path, encoding="utf-8").read().split("\n")
    i = 0
    while i < len(lines):
        m = re.match(r"^```(\S*)", lines[i])
        if m and "runnable" in m.group(1).split(","):
            j = i + 1
            while not lines[j].startswith("```"):
                j += 1
            blocks.append((i + 1, "\n".join(lines[i + 1:j])))
            i = j
        i += 1
    return blocks


def run_blocks(root, files):
    failures, debug = [], os.path.join(root, "target", "debug")
    env = dict(os.environ, PATH=debug + os.pathsep + os.environ["PATH"])
    for md in files:
        for line, code in runnable_blocks(md):
            code = re.sub(r"cargo run --release -p ([\w-]+) --", lambda m: os.path.join(debug, m.group(1)), code)
            where = f"{os.path.relpath(md, root)}:{line}"
            with tempfile.TemporaryDirectory() as work:
                start = time.monotonic()
                try:
                    done = subprocess.run(["bash", "-euo", "pipefail", "-c", code], cwd=work, env=env,
                                          capture_output=True, text=True, timeout=120)
                except subprocess.TimeoutExpired:
                    failures.append(f"{where}: the runnable block did not finish within 120 s")
                    continue
                took = time.monotonic() - start
                if done.returncode != 0:
                    failures.append(f"{where}: the runnable block failed (exit {done.returncode}):\n{done.stderr[-2000:]}")
                else:
                    print(f"docs: ran the block at {where} ({took:.1f} s)")
    return failures


def main():
    root, book = os.path.abspath(sys.argv[1]), os.path.abspath(sys.argv[2])
    src = os.path.join(root, "docs", "src")
    guide = [os.path.join(d, f) for d, _, fs in os.walk(src) for f in fs if f.endswith(".md")]
    decisions = os.path.join(root, "docs", "decisions")
    others = [os.path.join(root, "README.md")] + sorted(
        os.path.join(decisions, f) for f in os.listdir(decisions) if f.endswith(".md"))
    failures, ids = check_site(book)
    failures += check_markdown(root, book, ids, others)
    failures += run_blocks(root, sorted(guide) + others)
    failures = list(dict.fromkeys(failures))  # an image inside a link is one failure
    for f in failures:
        print("docs: FAILED:", f)
    print(f"docs: {len(ids)} pages, {len(failures)} failures")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
