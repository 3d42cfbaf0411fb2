"""Drives the page in Debian's chromium.

page_test.py BASE TOKEN SHOT [--real] [--wizard] [--selfcal] [--selfcal-restarted]

Default: the page loads and shows live data; a rate change reaches the acquisition; the Outlets
panel lists every outlet and turns OSC on and off in the outlets service, keeps a configured
Zenoh listen through its Set, and turns LSL on and off with liblsl's status shown; the favicon is inline;
the 3-D view draws the 8 sensors, both moments and the gaze; clearing the gaze reference shows
the hint and its one-click button, which sets one (the tracker's status says so); the filter
selector reaches the tracker; no text is clipped at 1400×1000 nor at 480 px wide; screenshots
SHOT (1400 wide) and SHOT with -narrow (480 wide).

--real (against `magtrack up`, whose poses are the tracker's): stricter checks the fakes'
constant poses cannot meet — every readout shows finite numbers, the torsion plot is empty
without a gaze reference and fills once the button set one (its points counted on the canvas,
data-points; no step of 180° or more: unwrapped), and switching the filter selector off and on
turns the stream's `filtered` null and back (read from the page and from a websockets client).

--wizard (against `magtrack up --scenario calibration`): the calibration wizard runs a session
to the end (progress shown, finish enabled once the coverage is reached, a calibration made and
in effect), then a second session is cancelled (the calibration in effect unchanged).

--selfcal (against `magtrack up --scenario refine`, a board with residues its factory calibration
does not know): the self-calibration wizard records the motion with the excitation bars filling
(a partial value seen, refine enabled once enough directions are excited), refines with the
progress shown, shows the residual before and after (after below before) and a row per sensor,
installs (the calibration in effect refined, saved as SHOT's stem + -installed.json); a second
session is cancelled (nothing changed).
--selfcal-restarted (the same system started again on the same state folder): the refinement
installed above is in effect again (the calibration and the tracker's sensor offsets and
structure), and the page says so."""
import json, math, re, sys, time, urllib.error, urllib.request
from playwright.sync_api import sync_playwright

base, token, shot = sys.argv[1], sys.argv[2], sys.argv[3]
real, wizard = "--real" in sys.argv[4:], "--wizard" in sys.argv[4:]
selfcal, restarted = "--selfcal" in sys.argv[4:], "--selfcal-restarted" in sys.argv[4:]
stem = shot[:-4] if shot.endswith(".png") else shot


def rest(method, path, body=None):
    req = urllib.request.Request(base + "/api/v1" + path, method=method,
                                 data=None if body is None else json.dumps(body).encode(),
                                 headers={"Authorization": "Bearer " + token, "Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.load(r)


def wait(what, ok, timeout=10.0):
    end = time.time() + timeout
    while time.time() < end:
        if ok():
            return
        time.sleep(0.1)
    raise AssertionError("timed out waiting for " + what)


# Every readout (element id) and what it must show: numbers, all finite, nothing missing.
READOUTS = ["ro-r", "ro-r-f", "ro-gaze", "ro-gaze-f", "ro-torsion", "ro-torsion-f", "ro-tilt", "ro-e", "ro-f",
            "ro-rms", "ro-link", "ro-loss"]
NUMBER = re.compile(r"[-−+]?(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?|NaN|Infinity", re.I)


def finite_numbers(text):
    """The numbers of a readout, or None if it shows a missing or non-finite value."""
    if not text or any(bad in text for bad in ("—", "null", "undefined", "needs", "no lock", "off")):
        return None
    values = [float(v.replace("−", "-")) for v in NUMBER.findall(text)]
    return values if values and all(math.isfinite(v) for v in values) else None


# Text that does not fit its box: an element whose content overflows it sideways, or that
# reaches beyond its section (or the header, or the window). Run in the page (evaluate is
# CDP's, not the page's eval: the CSP does not apply to it).
CLIPPED = """() => {
  const out = [];
  const vw = document.documentElement.clientWidth;
  if (document.documentElement.scrollWidth > vw + 1) out.push("page scrolls sideways: " + document.documentElement.scrollWidth + " > " + vw);
  for (const el of document.querySelectorAll("body *")) {
    if (!el.offsetParent && getComputedStyle(el).position !== "fixed") continue;   // not displayed
    const own = [...el.childNodes].some((n) => n.nodeType === 3 && n.textContent.trim());
    if (!own && !["INPUT", "SELECT", "BUTTON"].includes(el.tagName)) continue;
    const r = el.getBoundingClientRect();
    if (r.width === 0) continue;
    const box = el.closest("section, header, figure") || document.body;
    const b = box === el ? { left: 0, right: vw } : box.getBoundingClientRect();
    const what = el.tagName.toLowerCase() + (el.id ? "#" + el.id : "") + " " + JSON.stringify((el.textContent || el.value || "").trim().slice(0, 40));
    if (el.scrollWidth > el.clientWidth + 1 && el.clientWidth > 0 && !["INPUT", "SELECT", "TEXTAREA"].includes(el.tagName)
        && getComputedStyle(el).overflowX !== "visible") out.push("overflows its box: " + what);
    if (r.right > b.right + 1 || r.left < b.left - 1) out.push("beyond its panel: " + what + " " + r.left.toFixed(0) + "–" + r.right.toFixed(0) + " in " + b.left.toFixed(0) + "–" + b.right.toFixed(0));
    // The text itself (it may overflow an element that keeps its width, e.g. a table cell).
    if (own) {
      const range = document.createRange(); range.selectNodeContents(el);
      const t = range.getBoundingClientRect();
      if (t.width > 0 && (t.right > Math.min(b.right, r.right) + 1 || t.left < Math.max(b.left, r.left) - 1) && getComputedStyle(el).overflowX === "visible")
        out.push("text beyond its box: " + what);
    }
    if (r.right > vw + 1) out.push("beyond the window: " + what);
  }
  // A placeholder wider than its empty field.
  const g = document.createElement("canvas").getContext("2d");
  for (const el of document.querySelectorAll("input[placeholder]")) {
    if (el.value || !el.offsetParent) continue;
    const cs = getComputedStyle(el); g.font = cs.font;
    const room = el.clientWidth - parseFloat(cs.paddingLeft) - parseFloat(cs.paddingRight);
    if (g.measureText(el.placeholder).width > room + 1) out.push("placeholder clipped: input#" + el.id + " " + JSON.stringify(el.placeholder));
  }
  return out;
}"""

with sync_playwright() as p:
    browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=[
        "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run"])
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    foreign = []
    page.on("request", lambda r: foreign.append(r.url) if not r.url.startswith(base) and not r.url.startswith(base.replace("http", "ws")) and not r.url.startswith("data:") else None)
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(base + "/#token=" + token)
    # The page's CSP forbids eval, so poll from Python instead of wait_for_function.
    text = lambda sel: page.text_content(sel) or ""
    attr = lambda sel, name: page.get_attribute(sel, name) or ""
    wait("the stream", lambda: text("#status-ws") == "open")
    wait("100 poses", lambda: int(text("#pose-count") or 0) > 100)
    wait("acquisition status", lambda: "link ok" in text("#status-acq") or "link degraded" in text("#status-acq"))
    icon = page.get_attribute("link[rel=icon]", "href") or ""
    assert icon.startswith("data:image/"), f"favicon not inline: {icon[:60]}"

    def done(path):
        """The last screenshot, the browser closed, no page error, nothing fetched from elsewhere."""
        page.screenshot(path=path, full_page=True)
        browser.close()
        assert not errors, errors
        assert not foreign, f"requests outside the gateway: {foreign}"

    if selfcal or restarted:
        status = lambda: rest("GET", "/status")
        installed_file = stem + "-installed.json"
        wait("the tracker in lock", lambda: status()["tracker"]["status"]["state"] == "tracking", timeout=60)
        if restarted:
            with open(installed_file) as f:
                installed = json.load(f)
            wait("the refinement in effect on the page", lambda: installed["calibration"]["created_utc"] in text("#sc-now"), timeout=15)
            now = rest("GET", "/calibration")
            assert now["sensors"] == installed["calibration"]["sensors"] and now["frame"] == installed["calibration"]["frame"], now
            t = status()["tracker"]["status"]
            assert t["sensor_offsets_mm"] == installed["position_offsets_mm"], t["sensor_offsets_mm"]
            r = rest("GET", "/tracker/structure")
            assert abs(r["r11_mam2"] - installed["structure"]["r11_mam2"]) < 1e-9, (r, installed["structure"])
            shown = text("#sc-now")
            done(shot)
            print(f"playwright self-calibration after a restart: the refinement of {installed['calibration']['created_utc']} "
                  f"in effect again (calibration, sensor offsets, structure) and shown ({shown!r}); screenshot {shot}")
            sys.exit(0)
        before = rest("GET", "/calibration")
        wait("the self-calibration's first step", lambda: "Step 1 of 4" in text("#sc-step"))
        assert page.is_disabled("#sc-refine") and page.is_disabled("#sc-install") and page.is_disabled("#sc-cancel")
        page.click("#sc-start")
        wait("recording and measuring", lambda: "Step 2 of 4" in text("#sc-step") and rest("GET", "/calibration/excitation")["running"])
        partial = []
        def filling():
            value = float(attr("#sc-progress", "value") or 0)
            if 0 < value < 1:
                partial.append((value, text("#sc-detail")))
            return page.is_enabled("#sc-refine")
        wait("enough directions excited", filling, timeout=90)
        assert partial, "the excitation bar never showed a partial value"
        kinds = page.locator("#sc-kinds tr").count()
        assert kinds >= 2, f"{kinds} rows of kinds"
        samples = lambda: int((re.match(r"(\d+) samples", text("#sc-detail")) or [0, 0])[1])
        # 40 s of the board's time (the simulated board streams at 200 Sa/s).
        wait("8000 samples recorded", lambda: samples() >= 8000, timeout=90)
        recorded = text("#sc-detail")
        page.screenshot(path=stem + "-recording.png", full_page=True)
        page.click("#sc-refine")
        wait("refining", lambda: "Step 3 of 4" in text("#sc-step") or "Step 4 of 4" in text("#sc-step"), timeout=20)
        stages = set()
        def refined():
            stages.add(text("#sc-detail").split(" ")[0])
            return "Step 4 of 4" in text("#sc-step") or "failed" in text("#sc-step")
        wait("the refinement's result", refined, timeout=240)
        assert "Step 4 of 4" in text("#sc-step"), text("#sc-step")
        residual = text("#sc-residual")
        m = re.search(r"residual ([\d.]+) nT before → ([\d.]+) nT after", residual)
        assert m, residual
        before_nt, after_nt = float(m[1]), float(m[2])
        assert after_nt < 0.8 * before_nt, residual
        rows = page.locator("#sc-sensors tr").count()
        assert rows == 9, f"{rows} rows: a header and one per sensor expected"
        page.screenshot(path=stem + "-result.png", full_page=True)
        assert rest("GET", "/calibration") == before, "the result was put in effect before install"
        page.click("#sc-install")
        wait("installed", lambda: "Installed" in text("#sc-step") and "Step 1 of 4" in text("#sc-step"), timeout=20)
        made = rest("GET", "/calibration")
        assert made != before and " refined by " in made["frame"], made.get("frame")
        wait("the refinement in effect on the page", lambda: made["created_utc"] in text("#sc-now") and "refined by" in text("#sc-now"))
        wait("the tracker's sensors moved", lambda: status()["tracker"]["status"]["sensor_offsets_mm"] is not None)
        t = status()["tracker"]["status"]
        with open(installed_file, "w") as f:
            json.dump({"calibration": made, "position_offsets_mm": t["sensor_offsets_mm"], "structure": rest("GET", "/tracker/structure")}, f)
        # A second session, cancelled while recording: nothing changes.
        page.click("#sc-start")
        wait("the second session measuring", lambda: rest("GET", "/calibration/excitation")["samples"] > 50)
        page.click("#sc-cancel")
        wait("the cancellation", lambda: "Cancelled" in text("#sc-step"), timeout=15)
        assert not rest("GET", "/calibration/excitation")["running"]
        # The status is the acquisition's last published one (up to a period old).
        wait("the recording stopped", lambda: not status()["acquisition"]["status"]["recording"]["active"], timeout=5)
        assert rest("GET", "/calibration") == made, "a cancelled session changed the calibration"
        done(shot)
        print(f"playwright self-calibration: excitation shown filling ({partial[0][1]!r} at {partial[0][0]:.2f}), refine enabled; "
              f"recorded {recorded!r}; refined (stages {sorted(stages)}): {residual!r}; installed ({made['frame']}); "
              f"a second session cancelled, nothing changed; screenshots {stem}-recording.png, {stem}-result.png, {shot}")
        sys.exit(0)

    if wizard:
        status = lambda: rest("GET", "/status")["acquisition"]["status"]
        before = rest("GET", "/calibration")
        wait("the wizard's first step", lambda: "Step 1" in text("#cal-step"))
        assert page.is_disabled("#cal-finish") and page.is_disabled("#cal-cancel")
        page.click("#cal-start")
        wait("the session's progress", lambda: page.is_visible("#cal-progress-box") and "Step 2" in text("#cal-step"))
        wait("the progress bar moving", lambda: 0.1 < float(attr("#cal-progress", "value") or 0) < 1, timeout=30)
        progress_mid = float(attr("#cal-progress", "value") or 0)
        step_mid = text("#cal-step")
        page.screenshot(path=stem + "-calibrating.png", full_page=True)
        # The simulated array tumbles until the coverage the finish needs is reached.
        wait("the wizard's last step", lambda: "Step 3" in text("#cal-step") and page.is_enabled("#cal-finish"), timeout=90)
        detail_ready = text("#cal-detail")
        page.click("#cal-finish")
        wait("the session's end", lambda: not status()["calibrating"] and "Step 1" in text("#cal-step"), timeout=15)
        made = rest("GET", "/calibration")
        assert made and made != before and made["format"] == "magtrack-calibration", made
        wait("the calibration in effect on the page", lambda: made["created_utc"] in text("#cal-now"))
        # A second session, cancelled: its samples go, the calibration made above stays.
        page.click("#cal-start")
        wait("the second session collecting", lambda: status()["calibration_samples"] > 50)
        page.click("#cal-cancel")
        wait("the cancellation", lambda: not status()["calibrating"] and "Step 1" in text("#cal-step"), timeout=15)
        assert status()["calibration_session"] is None
        after = rest("GET", "/calibration")
        assert after == made, "a cancelled session changed the calibration in effect"
        done(shot)
        print(f"playwright wizard: session shown in progress ({step_mid!r}, bar {progress_mid:.2f}), finish enabled at "
              f"{detail_ready!r}, calibration made {made['created_utc']} (quality {made['quality']}) and in effect; a second "
              f"session cancelled, calibration unchanged; screenshots {stem}-calibrating.png, {shot}")
        sys.exit(0)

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
    # A Zenoh `listen` the page does not show (set here as the configuration file would) survives
    # a Set on the page: the page sends only the keys it shows, and a PUT keeps the others.
    outlets = lambda: rest("GET", "/outlets")
    listen = ["tcp/127.0.0.1:0"]
    rest("PUT", "/outlets/zenoh", {"listen": listen, "enabled": False, "samples": True})
    wait("the page showing the Zenoh settings", lambda: page.is_checked("#zn-samples"))
    page.uncheck("#zn-samples")
    page.click("#zn-set")
    wait("samples off in the outlets service", lambda: not outlets()["settings"]["zenoh"]["samples"])
    zenoh = outlets()["settings"]["zenoh"]
    assert zenoh["listen"] == listen, f"the page's Set erased the configured listen: {zenoh}"
    # LSL from the page: on (with the field stream), liblsl's status shown, then off.
    page.check("#lsl-on")
    page.check("#lsl-field")
    page.click("#lsl-set")
    wait("LSL on in the outlets service", lambda: outlets()["settings"]["lsl"]["enabled"])
    assert outlets()["settings"]["lsl"]["field"], outlets()["settings"]["lsl"]
    wait("liblsl's status on the page", lambda: text("#lsl-status").startswith(("streams open", "not open", "opening")))
    lsl_shown = text("#lsl-status")
    page.uncheck("#lsl-on")
    page.click("#lsl-set")
    wait("LSL off in the outlets service", lambda: not outlets()["settings"]["lsl"]["enabled"])
    wait("LSL off on the page", lambda: text("#lsl-status") == "off")

    # The 3-D view: the tracker's 8 sensors, both moments, the gaze.
    wait("the 3-D view's sensors and moments", lambda: attr("#view3d", "data-sensors") == "8" and attr("#view3d", "data-moments") == "2")

    # No gaze reference: the hint and its button; one click sets one.
    try:
        rest("DELETE", "/tracker/gaze-reference")
    except urllib.error.HTTPError as e:
        if e.code != 404:   # the fakes' tracker: 404 when none is set
            raise
    wait("the gaze-reference hint", lambda: page.is_visible("#torsion-hint") and page.is_visible("#gaze-here"))
    if real:
        wait("an empty torsion plot", lambda: attr("#plot-torsion", "data-points") == "0")
        wait("the torsion readout's hint", lambda: "needs a gaze reference" in text("#ro-torsion"))
    page.screenshot(path=stem + "-no-reference.png", full_page=True)
    page.click("#gaze-here")
    wait("the hint gone", lambda: not page.is_visible("#torsion-hint"), timeout=20)
    assert rest("GET", "/status")["tracker"]["status"]["gaze_reference"] is True
    torsion_points = 0
    if real:
        wait("the torsion plot filled", lambda: int(attr("#plot-torsion", "data-points") or 0) > 50, timeout=15)
        torsion_points = int(attr("#plot-torsion", "data-points"))
        wait("the gaze in the 3-D view", lambda: attr("#view3d", "data-gaze") == "true")
        # The lab's view: the 2-D trace of azimuth against elevation with the reference's target
        # (the page's default direction, straight ahead: azimuth 0, elevation 0).
        wait("the gaze trace filled", lambda: int(attr("#plot-gaze2d", "data-points") or 0) > 20, timeout=15)
        wait("the target marked", lambda: [abs(float(v)) for v in (attr("#plot-gaze2d", "data-target") or "9,9").split(",")] == [0.0, 0.0])
        wait("the gaze angles plotted", lambda: int(attr("#plot-gazeang", "data-points") or 0) > 20, timeout=15)

    # The filter selector: off, then One-Euro again, each reaching the tracker.
    page.select_option("#pose-filter", "off")
    wait("the filter off in the tracker", lambda: rest("GET", "/tracker/filter")["kind"] == "off")
    filter_seen = ""
    if real:
        import websockets.sync.client as wsc
        def stream_filtered(n=20):
            with wsc.connect(base.replace("http", "ws") + "/api/v1/stream/poses", open_timeout=5) as ws:
                msgs = [json.loads(ws.recv(timeout=5)) for _ in range(n)]
            return [m["filtered"] for m in msgs if m["status"] == 0]
        wait("the stream without filtered", lambda: "filter off" in text("#ro-r-f"))
        off = stream_filtered()
        assert off and all(f is None for f in off), off[:3]
    page.select_option("#pose-filter", "one_euro")
    wait("the filter on in the tracker", lambda: rest("GET", "/tracker/filter")["kind"] == "one_euro")
    if real:
        wait("the stream filtered again", lambda: finite_numbers(text("#ro-r-f")) is not None)
        on = stream_filtered()
        assert on and all(f is not None and all(math.isfinite(v) for v in f["r_mm"]) for f in on), on[:3]
        filter_seen = f"stream filtered null ×{len(off)} with off, set ×{len(on)} with One-Euro; "

    # The ambient model: chosen on the page, in effect in the tracker, shown from its status.
    page.select_option("#ambient", "uniform")
    page.click("#ambient-set")
    wait("the uniform model in the tracker", lambda: rest("GET", "/tracker/ambient")["model"] == "uniform")
    wait("the page shows it", lambda: text("#ambient-now").startswith("uniform"))
    page.select_option("#ambient", "auto")
    page.click("#ambient-set")
    wait("auto again", lambda: rest("GET", "/tracker/ambient")["model"] == "auto" and text("#ambient-now").startswith("auto"))
    ambient_seen = text("#ambient-now")

    # Every readout a finite number (the real tracker's poses; the fakes have no e/f, no filter).
    shown = {}
    if real:
        # e and f come from 15-parameter fits only: the mode selector asks for them (and auto
        # is restored after).
        page.select_option("#mode", "15")
        page.click("#mode-set")
        wait("15-parameter fits", lambda: rest("GET", "/tracker/mode")["fitting"] == 15)
        def all_finite():
            shown.clear()
            shown.update({i: text("#" + i) for i in READOUTS})
            return all(finite_numbers(v) is not None for v in shown.values())
        try:
            wait("every readout finite", all_finite, timeout=30)
        except AssertionError:
            raise AssertionError("readouts not finite: " + json.dumps({k: v for k, v in shown.items() if finite_numbers(v) is None}))
        step = float(attr("#plot-torsion", "data-max-step") or 0)
        assert step < 180, f"the torsion plot jumps {step}°: not unwrapped"
        page.select_option("#mode", "auto")
        page.click("#mode-set")
        wait("the mode auto again", lambda: rest("GET", "/tracker/mode")["mode"] == "auto")

    time.sleep(2)
    clipped = page.evaluate(CLIPPED)
    assert not clipped, "clipped at 1400×1000: " + "; ".join(clipped[:10])
    page.screenshot(path=shot, full_page=True)
    page.set_viewport_size({"width": 480, "height": 1000})
    time.sleep(1)
    clipped = page.evaluate(CLIPPED)
    assert not clipped, "clipped at 480 px: " + "; ".join(clipped[:10])
    page.screenshot(path=stem + "-narrow.png", full_page=True)
    count = page.text_content("#pose-count")
    browser.close()
assert not errors, errors
assert not foreign, f"requests outside the gateway: {foreign}"
print(f"playwright: page live ({count} poses), rate change reached the acquisition ({config}), "
      f"outlets panel {listed}, OSC on and off from the page, a configured Zenoh listen kept by the page's Set, "
      f"LSL on and off from the page (liblsl: {lsl_shown!r}), 3-D view with 8 sensors and 2 moments, "
      f"gaze reference set by the hint's button" + (f" (torsion plot 0 → {torsion_points} points)" if real else "")
      + f", filter selector off/on reached the tracker; {filter_seen}ambient uniform/auto reached the tracker ({ambient_seen!r}); "
      + (f"readouts {json.dumps(shown, ensure_ascii=False)}; " if real else "")
      + f"no clipped text at 1400 and 480 px; screenshots {shot}, {stem}-narrow.png, {stem}-no-reference.png")
