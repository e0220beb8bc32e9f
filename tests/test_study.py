"""The people study: scoring known votes, building the page, and voting in a real headless browser."""
from __future__ import annotations

import json
import re
import subprocess
import time
from pathlib import Path

import pytest

from bouncecomp.errors import InputError
from bouncecomp.evaluate.study import binomial_p_two_sided, format_score, make_study, score_study

from cdp import Browser, find_chromium


def write_key(path: Path, pairs: dict) -> Path:
    path.write_text(json.dumps({"methods": ["ours", "baseline"], "seed": 0, "pairs": pairs}))
    return path


def write_votes(path: Path, rows: list[tuple], header: str = "voter,pair,choice,time_ms") -> Path:
    path.write_text(header + "\n" + "".join(",".join(map(str, r)) + "\n" for r in rows))
    return path


# --- the exact binomial test ---------------------------------------------------------------------

def test_binomial_known_values():
    assert binomial_p_two_sided(9, 10) == 22 / 1024 == 0.021484375
    assert binomial_p_two_sided(1, 10) == 22 / 1024
    assert binomial_p_two_sided(5, 10) == 1.0
    assert binomial_p_two_sided(10, 10) == 2 / 1024
    assert binomial_p_two_sided(0, 0) == 1.0


def test_binomial_matches_scipy_where_available():
    stats = pytest.importorskip("scipy.stats")
    for k, n in [(3, 7), (12, 20), (60, 100), (0, 5), (140, 250)]:
        assert binomial_p_two_sided(k, n) == pytest.approx(stats.binomtest(k, n, 0.5).pvalue, rel=1e-9)


# --- scoring ------------------------------------------------------------------------------------

def test_score_nine_of_ten(tmp_path):
    # pair01: ours on the left; pair02: ours on the right. 9 of the 10 votes choose ours.
    key = write_key(tmp_path / "key.json", {"pair01": {"photo": "kitchen", "left": "ours", "right": "baseline"},
                                            "pair02": {"photo": "garden", "left": "baseline", "right": "ours"}})
    rows = [(f"v{i}", "pair01", "left", 900) for i in range(5)]
    rows += [(f"v{i}", "pair02", "right", 800) for i in range(4)] + [("v4", "pair02", "left", 700)]
    result = score_study(write_votes(tmp_path / "votes.csv", rows), key)

    assert result["voters"] == 5
    o = result["overall"]
    assert o["votes"] == 10 and o["counts"] == {"ours": 9, "baseline": 1}
    assert o["rates"]["ours"] == 0.9 and o["rates"]["baseline"] == pytest.approx(0.1)
    assert o["p_value"] == 0.021484375
    kitchen, garden = result["per_photo"]["kitchen"], result["per_photo"]["garden"]
    assert kitchen["counts"] == {"ours": 5, "baseline": 0} and kitchen["p_value"] == 2 / 32
    assert garden["counts"] == {"ours": 4, "baseline": 1} and garden["rates"]["ours"] == 0.8
    assert garden["p_value"] == 12 / 32

    table = format_score(result)
    assert "90.0% of 10 votes (5 voters) preferred ours" in table
    assert "| **all** | 10 | 9 | 1 | 90.0% | 0.0215 |" in table
    assert "| kitchen | 5 | 5 | 0 | 100.0% | 0.0625 |" in table


def test_score_even_split_and_repeat_votes(tmp_path):
    key = write_key(tmp_path / "key.json", {"pair01": {"photo": "p", "left": "baseline", "right": "ours"}})
    rows = [(f"v{i}", "pair01", "left" if i % 2 else "right", 10) for i in range(10)]
    rows.append(("v0", "pair01", "left", 10))  # v0 changes their mind: counts once, last answer
    rows.append(("v0", "pair01", "right", 10))
    result = score_study(write_votes(tmp_path / "votes.csv", rows), key)
    assert result["overall"]["counts"] == {"ours": 5, "baseline": 5}
    assert result["overall"]["rates"] == {"ours": 0.5, "baseline": 0.5}
    assert result["overall"]["p_value"] == 1.0


def test_score_errors(tmp_path):
    key = write_key(tmp_path / "key.json", {"pair01": {"photo": "p", "left": "ours", "right": "baseline"}})
    with pytest.raises(InputError, match="file not found") as exc:
        score_study(tmp_path / "nope.csv", key)
    assert exc.value.path == str(tmp_path / "nope.csv")
    with pytest.raises(InputError, match="file not found"):
        score_study(write_votes(tmp_path / "v.csv", []), tmp_path / "nokey.json")

    bad = write_votes(tmp_path / "cols.csv", [("v1", "pair01", 5)], header="voter,pair,time_ms")
    with pytest.raises(InputError, match="lacks column.*choice") as exc:
        score_study(bad, key)
    assert exc.value.path == str(bad)
    with pytest.raises(InputError, match=r"line 3: pair 'pair09' is not in the key"):
        score_study(write_votes(tmp_path / "p.csv", [("v1", "pair01", "left", 1), ("v1", "pair09", "left", 1)]), key)
    with pytest.raises(InputError, match="choice must be left or right"):
        score_study(write_votes(tmp_path / "c.csv", [("v1", "pair01", "middle", 1)]), key)
    (tmp_path / "junk.json").write_text("[1, 2]")
    with pytest.raises(InputError, match="not a study key"):
        score_study(write_votes(tmp_path / "v2.csv", []), tmp_path / "junk.json")


# --- building the page ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def clips(tmp_path_factory) -> list[tuple[str, Path, Path]]:
    """Four photos, each with a tiny 1 s H.264 clip per method (different test patterns)."""
    ffmpeg = pytest.importorskip("imageio_ffmpeg").get_ffmpeg_exe()
    d = tmp_path_factory.mktemp("clips")
    items = []
    for i in range(4):
        paths = []
        for method, src in (("ours", "testsrc"), ("baseline", "smptebars")):
            p = d / f"photo{i}_{method}.mp4"
            subprocess.run([ffmpeg, "-hide_banner", "-loglevel", "error", "-y", "-f", "lavfi",
                            "-i", f"{src}=size=64x48:rate=10", "-t", "1", "-pix_fmt", "yuv420p",
                            "-c:v", "libx264", str(p)], check=True, timeout=60)
            paths.append(p)
        items.append((f"photo{i}", *paths))
    return items


def test_make_study_is_blind_and_seeded(clips, tmp_path):
    index = make_study(clips, tmp_path / "s1", methods=("ours", "baseline"), seed=7)
    assert index == tmp_path / "s1" / "index.html"
    key = json.loads((tmp_path / "s1" / "key.json").read_text())
    assert key["methods"] == ["ours", "baseline"] and len(key["pairs"]) == 4
    assert {p["photo"] for p in key["pairs"].values()} == {"photo0", "photo1", "photo2", "photo3"}
    assert all({p["left"], p["right"]} == {"ours", "baseline"} for p in key["pairs"].values())

    names = sorted(f.name for f in (tmp_path / "s1" / "clips").iterdir())
    assert names == [f"pair{i:02d}_{side}.mp4" for i in range(1, 5) for side in ("left", "right")]
    for name in names:
        assert not re.search("ours|baseline|photo", name)

    # Each copied clip is the right method's clip, as the key says.
    by_photo = {photo: {"ours": a, "baseline": b} for photo, a, b in clips}
    for pair, entry in key["pairs"].items():
        for side in ("left", "right"):
            copied = (tmp_path / "s1" / "clips" / f"{pair}_{side}.mp4").read_bytes()
            assert copied == by_photo[entry["photo"]][entry[side]].read_bytes()

    # Same seed: same study. Other seeds: a different side/order for some seed.
    make_study(clips, tmp_path / "s2", methods=("ours", "baseline"), seed=7)
    assert (tmp_path / "s2" / "key.json").read_text() == (tmp_path / "s1" / "key.json").read_text()
    assert (tmp_path / "s2" / "index.html").read_text() == index.read_text()
    others = []
    for seed in range(8):
        make_study(clips, tmp_path / "s3", methods=("ours", "baseline"), seed=seed)
        others.append(json.loads((tmp_path / "s3" / "key.json").read_text())["pairs"])
    assert len({json.dumps(p, sort_keys=True) for p in others}) > 1
    lefts = [p["left"] for pairs in others for p in pairs.values()]
    assert "ours" in lefts and "baseline" in lefts

    html = index.read_text()
    assert not re.search(r"https?://", html)
    assert not re.search(r"<(script|link|img|video)[^>]+(src|href)=", html)  # nothing external
    assert "key.json" not in html and "ours" not in html and "baseline" not in html and "photo0" not in html
    assert "Which looks more realistic?" in html and "Download votes" in html


def test_make_study_errors(clips, tmp_path):
    photo, a, _ = clips[0]
    with pytest.raises(InputError, match="clip not found"):
        make_study([(photo, a, tmp_path / "missing.mp4")], tmp_path / "s")
    gif = tmp_path / "x.gif"
    gif.write_bytes(b"GIF89a")
    with pytest.raises(InputError, match="differ in type"):
        make_study([(photo, a, gif)], tmp_path / "s")
    txt = tmp_path / "x.txt"
    txt.write_text("no")
    with pytest.raises(InputError, match="clip must be one of"):
        make_study([(photo, txt, txt)], tmp_path / "s")
    with pytest.raises(InputError, match="two different method names"):
        make_study(clips, tmp_path / "s", methods=("ours", "ours"))
    with pytest.raises(InputError, match="no clips"):
        make_study([], tmp_path / "s")


# --- a real browser ---------------------------------------------------------------------------

CHROMIUM = find_chromium()


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium binary on PATH (Debian: apt-get install -y chromium)")
def test_page_in_headless_chromium(clips, tmp_path):
    index = make_study(clips[:2], tmp_path / "study", methods=("ours", "baseline"), seed=1)
    with Browser(CHROMIUM, index.as_uri(), tmp_path / "profile") as page:
        page.evaluate("document.getElementById('voter').value = 'tester'; document.getElementById('begin').click()")
        playing = page.wait_for("""(() => {
            const v = [...document.querySelectorAll('video')];
            return v.length === 2 && v.every(x => x.readyState >= 2 && x.currentTime > 0 && !x.paused)
                && v.map(x => x.currentSrc);
        })()""", timeout=10)
        assert [src.rsplit("/", 1)[1] for src in playing] == ["pair01_left.mp4", "pair01_right.mp4"]

        page.evaluate("document.getElementById('pick-left').click()")
        votes = page.evaluate("window.votes")
        assert len(votes) == 1
        assert votes[0]["voter"] == "tester" and votes[0]["pair"] == "pair01" and votes[0]["choice"] == "left"
        assert votes[0]["time_ms"] >= 0
        stored = json.loads(page.evaluate("localStorage.getItem(Object.keys(localStorage)[0])"))
        assert stored == votes
        assert page.evaluate("document.getElementById('progress').textContent") == "Pair 2 of 2"

        # The keyboard works too, and the study ends after the last pair.
        page.evaluate("document.dispatchEvent(new KeyboardEvent('keydown', {key: 'ArrowRight'}))")
        assert [v["choice"] for v in page.evaluate("window.votes")] == ["left", "right"]
        assert page.evaluate("!document.getElementById('done').classList.contains('hidden')")

        # "Download votes" saves the CSV (a Blob) into the download folder.
        downloads = tmp_path / "downloads"
        page.call("Browser.setDownloadBehavior", behavior="allow", downloadPath=str(downloads))
        page.evaluate("document.getElementById('download').click()")
        deadline = time.monotonic() + 10
        while not (saved := [f for f in downloads.glob("*.csv")]) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert len(saved) == 1, f"no CSV downloaded: {list(downloads.glob('*'))}"
        time.sleep(0.2)
        csv_text = saved[0].read_text()
        assert csv_text == page.evaluate("votesCsv()")

    # The CSV the page downloads scores against the key.
    assert csv_text.splitlines()[0] == "voter,pair,choice,time_ms"
    (tmp_path / "votes.csv").write_text(csv_text)
    result = score_study(tmp_path / "votes.csv", tmp_path / "study" / "key.json")
    assert result["overall"]["votes"] == 2 and result["voters"] == 1


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium binary on PATH (Debian: apt-get install -y chromium)")
def test_webm_and_gif_pairs_play(tmp_path):
    """VP8 WebM goes in <video> like MP4; a GIF pair is shown as two <img>."""
    ffmpeg = pytest.importorskip("imageio_ffmpeg").get_ffmpeg_exe()
    items = []
    for suffix, codec in ((".webm", ["-c:v", "libvpx"]), (".gif", [])):
        paths = []
        for src in ("testsrc", "smptebars"):
            p = tmp_path / f"{src}{suffix}"
            subprocess.run([ffmpeg, "-hide_banner", "-loglevel", "error", "-y", "-f", "lavfi",
                            "-i", f"{src}=size=64x48:rate=10", "-t", "1", *codec, str(p)], check=True, timeout=60)
            paths.append(p)
        items.append((suffix, *paths))
    index = make_study(items, tmp_path / "study", methods=("ours", "baseline"), seed=0)
    kinds = {pair: Path(p).suffix for pair, p in
             ((n.name.split("_")[0], n) for n in (tmp_path / "study" / "clips").iterdir())}
    with Browser(CHROMIUM, index.as_uri(), tmp_path / "profile") as page:
        page.evaluate("document.getElementById('voter').value = 'tester'; document.getElementById('begin').click()")
        for pair in ("pair01", "pair02"):
            if kinds[pair] == ".gif":
                ok = "[...document.querySelectorAll('.pair img')].filter(x => x.naturalWidth === 64).length === 2"
            else:
                ok = ("[...document.querySelectorAll('video')].filter(x => x.readyState >= 2 && x.currentTime > 0)"
                      ".length === 2")
            page.wait_for(ok, timeout=10)
            page.evaluate("document.getElementById('pick-right').click()")
        assert [v["pair"] for v in page.evaluate("window.votes")] == ["pair01", "pair02"]


def test_cli_study_score_reads_several_vote_files(tmp_path):
    from typer.testing import CliRunner

    from bouncecomp.cli import app

    key = write_key(tmp_path / "key.json", {"pair01": {"photo": "hall", "left": "ours", "right": "baseline"}})
    a = write_votes(tmp_path / "a.csv", [("ann", "pair01", "left", 500)])
    b = write_votes(tmp_path / "b.csv", [("bob", "pair01", "left", 400), ("cy", "pair01", "right", 300)])
    r = CliRunner().invoke(app, ["study", "score", str(a), str(b), "--key", str(key), "--json"])
    assert r.exit_code == 0, r.output
    result = json.loads(r.output)
    assert result["voters"] == 3 and result["overall"]["counts"] == {"ours": 2, "baseline": 1}
    r = CliRunner().invoke(app, ["study", "score", str(tmp_path / "missing.csv"), "--key", str(key)])
    assert r.exit_code == 2 and "missing.csv" in r.output and "Traceback" not in r.output

