"""Drives the page in Debian's chromium: loads, shows live data, a rate change reaches the
(fake) acquisition, the Outlets panel lists every outlet and enables and disables OSC in the
outlets service, and a screenshot is saved."""
import json, sys, time, urllib.request
from playwright.sync_api import sync_playwright

base, token, shot = sys.argv[1], sys.argv[2], sys.argv[3]
with sync_playwright() as p:
    browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=[
        "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run"])
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    foreign = []
    page.on("request", lambda r: foreign.append(r.url) if not r.url.startswith(base) and not r.url.startswith(base.replace("http", "ws")) else None)
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(base + "/#token=" + token)
    # The page's CSP forbids eval, so poll from Python instead of wait_for_function.
    def wait(what, ok, timeout=10.0):
        end = time.time() + timeout
        while time.time() < end:
            if ok():
                return
            time.sleep(0.1)
        raise AssertionError("timed out waiting for " + what)
    text = lambda sel: page.text_content(sel) or ""
    wait("the stream", lambda: text("#status-ws") == "open")
    wait("100 poses", lambda: int(text("#pose-count") or 0) > 100)
    wait("acquisition status", lambda: "link ok" in text("#status-acq"))
    page.fill("#rate", "50")
    page.click("#apply-config")
    wait("the new rate", lambda: text("#config-now").startswith("50 Sa/s"))
    with urllib.request.urlopen(base + "/api/v1/acquisition/config") as r:
        config = json.load(r)
    assert config["rate_hz"] == 50, config
    # The Outlets panel: every outlet listed; OSC set from the page reaches the outlets service.
    rows = page.locator("#outlets tr")
    wait("the outlets table", lambda: rows.count() == 5)
    listed = [(rows.nth(i).locator("td").first.text_content() or "").split()[0] for i in range(5)]
    assert listed == ["lsl", "opentrack", "osc", "zenoh", "file"], listed
    page.check("#osc-on")
    page.fill("#osc-addr", "127.0.0.1:9")
    page.click("#osc-set")
    wait("OSC on in the table", lambda: "osc on" in text("#outlets"))
    with urllib.request.urlopen(base + "/api/v1/outlets") as r:
        osc = next(o for o in json.load(r)["outlets"] if o["name"] == "osc")
    assert osc["enabled"] and osc["target"] == "127.0.0.1:9", osc
    page.uncheck("#osc-on")
    page.click("#osc-set")
    wait("OSC off in the table", lambda: "osc off" in text("#outlets"))
    time.sleep(2)
    page.screenshot(path=shot, full_page=True)
    count = page.text_content("#pose-count")
    browser.close()
assert not errors, errors
assert not foreign, f"requests outside the gateway: {foreign}"
print(f"playwright: page live ({count} poses), rate change reached the acquisition ({config}), "
      f"outlets panel {listed}, OSC on and off from the page, screenshot {shot}")
