"""The monitor's page in a real headless browser (the system's Chromium, driven by selenium through the system's
chromedriver), with every host name but 127.0.0.1 unresolvable and a dead proxy for everything else: the page
and its scripts load from the monitor alone, the graph has N nodes and the latest round's links, and the curves
have one point per episode played. A screenshot is saved under test-artifacts/.

The monitor runs as its own role (``python -m monitor --run-id --connect``), as on another host: it outlives the
run, so the page is read once every episode is in."""
from __future__ import annotations

import re
import shutil
import time

import pytest

from launch.run_swarm import free_port
from monitor_helpers import by_episode, env_points, standalone_monitor, wait_state
from swarm_helpers import FAST, ROOT, finish, id_list, swarm
from swarm_consensus.graph import sample_graph

N, EPISODES, SEED, FAILURE_RATE = 3, 8, 0, 0.4   # seed 0: the last round keeps 2 of the 3 links
ARTIFACTS = ROOT / "test-artifacts"
CHROMIUM = next(filter(None, map(shutil.which, ("chromium", "chromium-browser", "google-chrome"))), None)
CHROMEDRIVER = shutil.which("chromedriver")


def browser():
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (pip install -e .[test])")
    from selenium.webdriver.chrome.service import Service
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1500,1150",
                # the outside network, cut: no name resolves but 127.0.0.1, and anything else goes to a dead proxy
                "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1", "--proxy-server=http://127.0.0.1:9",
                "--no-first-run", "--disable-background-networking", "--disable-component-update"):
        opts.add_argument(arg)
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)


def last_round_reported(graph: dict | None, k: int) -> bool:
    return graph is not None and graph["round"] == k and all(n["reported"] for n in graph["nodes"])


def wait_js(driver, script: str, done, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while True:
        value = driver.execute_script(script)
        if done(value):
            return value
        assert time.monotonic() < deadline, f"{what}: {value!r}"
        time.sleep(0.1)


@pytest.mark.timeout(240)
@pytest.mark.skipif(CHROMIUM is None or CHROMEDRIVER is None,
                    reason="no chromium + chromedriver here (apt-get install chromium chromium-driver)")
def test_the_page_in_a_headless_browser_shows_the_graph_and_one_point_per_episode(tmp_path):
    out = tmp_path / "run"
    http_port, zenoh_port = free_port(), free_port()
    rendezvous = f"tcp/127.0.0.1:{zenoh_port}"
    run_id = "browser-test"
    base = f"http://127.0.0.1:{http_port}"
    with standalone_monitor(run_id, rendezvous, http_port, tmp_path / "monitor.log"):
        with swarm(out, "--agents", str(N), "--episodes", str(EPISODES), "--seed", str(SEED), *FAST,
                   "--run-id", run_id, "--rendezvous", rendezvous, "--graph", "all",
                   "--link-failure-rate", str(FAILURE_RATE), timeout_s=180) as proc:
            assert finish(proc) == 0
        k = EPISODES - 1   # the last round; its links are drawn once every agent's report of it is in
        state = wait_state(base, lambda s: env_points(s) == EPISODES and last_round_reported(s.get("graph"), k), None, 10,
                           "every episode and every agent's report of the last round on the monitor")
        rows = [by_episode(out / f"agent_{i}.csv")[EPISODES - 1] for i in range(N)]
        driver = browser()
        try:
            driver.get(base + "/")
            html = driver.page_source
            foreign = {u for u in re.findall(r"https?://[^\s\"'<>)]+", html) if not u.startswith(base)}
            assert not foreign, f"the page names other origins: {foreign}"
            wait_js(driver, "return window.monitor && window.monitor.state.series.env"
                            " ? window.monitor.state.series.env.episode.length : -1",
                    lambda v: v == EPISODES, 30, "episodes on the page")
            wait_js(driver, "const g = window.monitor.state.graph; return g ? [g.round, g.nodes.every(n => n.reported),"
                            " document.getElementById('round').textContent] : null",
                    lambda v: v == [k, True, str(k)], 30, "the last round's graph on the page")
            assert driver.execute_script("return typeof uPlot") == "function"   # the vendored chart library ran
            resources = driver.execute_script("return performance.getEntriesByType('resource').map(e => e.name)")
            assert resources and all(r.startswith(base + "/") for r in resources), resources

            # the curves: one point per episode played, on every chart
            points = driver.execute_script(
                "const c = window.monitor.charts; return Object.fromEntries(Object.keys(c).map(k => [k, c[k].data[0].length]))")
            assert points == {k: EPISODES for k in ("return", "cost", "disagreement", "time", "lambda", "alpha")}
            lam = driver.execute_script("return window.monitor.charts.lambda.data.slice(1).map(s => s[s.length - 1])")
            assert lam == [float(r["lambda"]) for r in rows]

            # the graph of the last round: N nodes, its links as the agents logged them, and the injected ones
            assert driver.execute_script("return document.querySelectorAll('#graph circle.node').length") == N
            links = driver.execute_script(
                "return [...document.querySelectorAll('#graph line.link')].map(l => [+l.dataset.source,"
                " +l.dataset.target, l.dataset.status, +l.dataset.weight])")
            after, before = sample_graph(N, k, SEED, "all", 0.4, FAILURE_RATE), sample_graph(N, k, SEED, "all", 0.4)
            logged = {(i, j) for i in range(N) for j in id_list(rows[i]["neighbours"]) if i < j}
            assert {(i, j) for i, j, s, _ in links if s != "injected"} == logged == \
                {(i, j) for i in range(N) for j in range(i + 1, N) if after[i, j]}
            assert {(i, j) for i, j, s, _ in links if s == "injected"} == \
                {(i, j) for i in range(N) for j in range(i + 1, N) if before[i, j] and not after[i, j]}
            for i, j, status, weight in links:
                if status != "injected":
                    mixed = j in id_list(rows[i]["received_from"]) and i in id_list(rows[j]["received_from"])
                    assert status == ("mixed" if mixed else status) and (status == "mixed") == mixed
                    assert weight == pytest.approx(1 / (1 + max(after[i].sum(), after[j].sum())))
            hover = driver.execute_script("return [...document.querySelectorAll('#graph line.link')].map("
                                          "l => [l.dataset.status, l.querySelector('title').textContent])")
            for status, title in hover:   # the Metropolis weight on hover, for every link the round had
                assert ("Metropolis weight w = " in title) == (status != "injected"), title
            assert state["graph"]["round"] == k
            rows_shown = driver.execute_script("return document.querySelectorAll('#processes tbody tr').length")
            assert rows_shown == N + 2
            ARTIFACTS.mkdir(exist_ok=True)
            shot = ARTIFACTS / "monitor_browser.png"
            assert driver.save_screenshot(str(shot)) and shot.stat().st_size > 10_000
        finally:
            driver.quit()
