"""A side-by-side preference study for people: build the voting page, then score the votes.

``make_study`` turns pairs of rendered clips (method A, method B of the same photo) into a
folder that opens from disk in any browser: neutral clip names, a seeded random side and
order per pair, a secret ``key.json`` and a self-contained ``index.html``. Voters pick the
clip that looks more realistic and download their votes as CSV. ``score_study`` maps the
votes back to methods and tests the preference against chance (exact binomial, 50%).
"""
from __future__ import annotations

import csv
import hashlib
import json
import math
import random
import shutil
from pathlib import Path

from bouncecomp.errors import InputError

CLIP_TYPES = (".mp4", ".webm", ".gif")  # H.264 MP4 and VP8/VP9 WebM play in <video>; GIF in <img>
VOTE_COLUMNS = ("voter", "pair", "choice", "time_ms")


def make_study(clips: list[tuple[str, Path, Path]], out: Path, *, methods=("A-name", "B-name"),
               seed: int = 0) -> Path:
    """Write a blind A/B study to ``out``; return the path of its ``index.html``.

    ``clips``: (photo name, clip of method A, clip of method B) per photo. Each pair's two
    clips must be the same type (.mp4, .webm or .gif), or the format would give the method away.
    """
    methods = tuple(str(m) for m in methods)
    if len(methods) != 2 or methods[0] == methods[1] or not all(methods):
        raise InputError(f"need two different method names, got {methods!r}")
    if not clips:
        raise InputError("no clips to compare")
    for photo, clip_a, clip_b in clips:
        for clip in (Path(clip_a), Path(clip_b)):
            if not clip.is_file():
                raise InputError("clip not found", path=clip)
            if clip.suffix.lower() not in CLIP_TYPES:
                raise InputError(f"clip must be one of {', '.join(CLIP_TYPES)}", path=clip)
        if Path(clip_a).suffix.lower() != Path(clip_b).suffix.lower():
            raise InputError(f"the two clips of {photo!r} differ in type ({Path(clip_a).name}, "
                             f"{Path(clip_b).name}); render both the same way")

    out = Path(out)
    clip_dir = out / "clips"
    clip_dir.mkdir(parents=True, exist_ok=True)
    for old in clip_dir.glob("pair*_*"):  # a rerun must not leave stale clips behind
        old.unlink()

    rng = random.Random(seed)
    order = list(range(len(clips)))
    rng.shuffle(order)
    width = max(2, len(str(len(clips))))
    key = {"methods": list(methods), "seed": seed, "pairs": {}}
    page_pairs = []
    for i, src in enumerate(order, start=1):
        photo, clip_a, clip_b = clips[src]
        pair = f"pair{i:0{width}d}"
        a_left = rng.random() < 0.5
        left, right = (clip_a, clip_b) if a_left else (clip_b, clip_a)
        suffix = Path(clip_a).suffix.lower()
        names = {}
        for side, clip in (("left", left), ("right", right)):
            names[side] = f"clips/{pair}_{side}{suffix}"
            shutil.copyfile(clip, out / names[side])
        key["pairs"][pair] = {"photo": str(photo),
                              "left": methods[0] if a_left else methods[1],
                              "right": methods[1] if a_left else methods[0]}
        page_pairs.append({"pair": pair, "left": names["left"], "right": names["right"],
                           "kind": "img" if suffix == ".gif" else "video"})

    (out / "key.json").write_text(json.dumps(key, indent=2) + "\n")
    # An id that keeps this study's saved votes apart from another study's in the same browser.
    study_id = hashlib.sha1(json.dumps(page_pairs).encode()).hexdigest()[:10]
    data = json.dumps({"id": study_id, "pairs": page_pairs}).replace("</", "<\\/")
    index = out / "index.html"
    index.write_text(_PAGE.replace("__STUDY__", data))
    return index


def binomial_p_two_sided(k: int, n: int) -> float:
    """Exact two-sided binomial test of k successes in n trials against p = 0.5."""
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(k, n - k) + 1))
    return min(1.0, 2 * tail / 2**n)


def _tally(choices: list[str], methods: list[str]) -> dict:
    n = len(choices)
    counts = {m: choices.count(m) for m in methods}
    return {"votes": n, "counts": counts, "rates": {m: (c / n if n else 0.0) for m, c in counts.items()},
            "p_value": binomial_p_two_sided(counts[methods[0]], n)}


def score_study(votes_csv: Path | list[Path], key_json: Path) -> dict:
    """Count which method each vote chose, overall and per photo, with exact binomial p-values.

    ``votes_csv``: one downloaded votes file or several (one per voter). A voter who
    answered the same pair twice counts once (their last answer).
    """
    files = [Path(f) for f in votes_csv] if isinstance(votes_csv, (list, tuple)) else [Path(votes_csv)]
    key_json = Path(key_json)
    for f in (*files, key_json):
        if not f.is_file():
            raise InputError("file not found", path=f)
    try:
        key = json.loads(key_json.read_text())
        methods, pairs = list(key["methods"]), key["pairs"]
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(f"not a study key (want 'methods' and 'pairs'): {exc}", path=key_json) from None

    answers: dict[tuple[str, str], str] = {}
    for votes_csv in files:
        _read_votes(votes_csv, key_json, pairs, answers)

    by_photo: dict[str, list[str]] = {}
    for (_, pair), method in answers.items():
        by_photo.setdefault(pairs[pair]["photo"], []).append(method)
    return {"methods": methods,
            "voters": len({voter for voter, _ in answers}),
            "overall": _tally(list(answers.values()), methods),
            "per_photo": {photo: _tally(ch, methods) for photo, ch in sorted(by_photo.items())}}


def _read_votes(votes_csv: Path, key_json: Path, pairs: dict, answers: dict) -> None:
    with open(votes_csv, newline="", encoding="utf-8-sig") as fh:
        reader = csv.DictReader(fh)
        missing = [c for c in ("voter", "pair", "choice") if c not in (reader.fieldnames or [])]
        if missing:
            raise InputError(f"votes CSV lacks column(s) {', '.join(missing)}; want {','.join(VOTE_COLUMNS)}",
                             path=votes_csv)
        for line, row in enumerate(reader, start=2):
            pair, choice = (row["pair"] or "").strip(), (row["choice"] or "").strip().lower()
            if pair not in pairs:
                raise InputError(f"line {line}: pair {pair!r} is not in the key {key_json.name}", path=votes_csv)
            if choice not in ("left", "right"):
                raise InputError(f"line {line}: choice must be left or right, got {row['choice']!r}",
                                 path=votes_csv)
            answers[((row["voter"] or "").strip(), pair)] = pairs[pair][choice]


def format_score(result: dict) -> str:
    """A Markdown table of ``score_study``'s result, with a one-line summary on top."""
    a, b = result["methods"]
    o = result["overall"]
    lines = [f"{o['rates'][a]:.1%} of {o['votes']} votes ({result['voters']} voters) preferred {a} "
             f"over {b} (two-sided exact binomial p = {o['p_value']:.3g}).", "",
             f"| photo | votes | {a} | {b} | {a} rate | p |", "|---|---:|---:|---:|---:|---:|"]
    rows = [(name, t) for name, t in result["per_photo"].items()] + [("**all**", o)]
    for name, t in rows:
        lines.append(f"| {name} | {t['votes']} | {t['counts'][a]} | {t['counts'][b]} | "
                     f"{t['rates'][a]:.1%} | {t['p_value']:.3g} |")
    return "\n".join(lines) + "\n"


_PAGE = r"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>Which looks more realistic?</title>
<style>
  body { font-family: sans-serif; margin: 0; padding: 1em; background: #222; color: #eee; text-align: center; }
  .hidden { display: none; }
  .pair { display: flex; gap: 1em; justify-content: center; align-items: flex-start; }
  .pair > div { flex: 1; max-width: 48vw; }
  .pair video, .pair img { width: 100%; max-height: 70vh; object-fit: contain; background: #000; }
  button { font-size: 1.1em; padding: 0.5em 1.5em; margin: 0.5em; cursor: pointer; }
  input { font-size: 1.1em; padding: 0.4em; }
  #progress, .hint { color: #aaa; }
</style>
</head>
<body>
<section id="start">
  <h1>Which looks more realistic?</h1>
  <p>You will see pairs of short clips. For each pair, pick the one that looks more realistic.</p>
  <p><label>Your name or id: <input id="voter" autocomplete="off"></label></p>
  <p><button id="begin">Start</button></p>
  <p id="start-msg"></p>
</section>
<section id="trial" class="hidden">
  <p id="progress"></p>
  <h2>Which looks more realistic?</h2>
  <div class="pair">
    <div id="left-box"></div>
    <div id="right-box"></div>
  </div>
  <p><button id="pick-left">&larr; Left</button><button id="pick-right">Right &rarr;</button></p>
  <p class="hint">Keys: &larr; or 1 for left, &rarr; or 2 for right.</p>
</section>
<section id="done" class="hidden">
  <h2>Thank you!</h2>
  <p>Please download your votes and send the file back.</p>
  <p><button id="next-voter">Next voter</button></p>
</section>
<p><button id="download">Download votes</button> <span id="count" class="hint"></span></p>
<script>
"use strict";
const STUDY = __STUDY__;
const STORE = "bouncecomp-study-votes-" + STUDY.id;
window.votes = [];
try { window.votes = JSON.parse(localStorage.getItem(STORE) || "[]"); } catch (e) { /* no storage */ }

let voter = "";
let index = 0;
let shownAt = 0;
const $ = (id) => document.getElementById(id);

function save() {
  try { localStorage.setItem(STORE, JSON.stringify(window.votes)); } catch (e) { /* no storage */ }
  $("count").textContent = window.votes.length + " vote(s) recorded";
}

function media(kind, src) {
  const el = document.createElement(kind);
  el.src = src;
  if (kind === "video") {
    el.autoplay = true; el.loop = true; el.muted = true; el.playsInline = true;
    el.setAttribute("muted", ""); el.setAttribute("playsinline", "");
    const p = el.play(); if (p) p.catch(() => {});
  }
  return el;
}

function show() {
  if (index >= STUDY.pairs.length) {
    $("left-box").textContent = ""; $("right-box").textContent = "";
    $("trial").classList.add("hidden"); $("done").classList.remove("hidden");
    return;
  }
  const p = STUDY.pairs[index];
  $("progress").textContent = "Pair " + (index + 1) + " of " + STUDY.pairs.length;
  $("left-box").replaceChildren(media(p.kind, p.left));
  $("right-box").replaceChildren(media(p.kind, p.right));
  shownAt = performance.now();
}

function vote(choice) {
  if ($("trial").classList.contains("hidden") || index >= STUDY.pairs.length) return;
  window.votes.push({ voter: voter, pair: STUDY.pairs[index].pair, choice: choice,
                      time_ms: Math.round(performance.now() - shownAt) });
  save();
  index += 1;
  show();
}

function begin() {
  voter = $("voter").value.trim();
  if (!voter) { $("start-msg").textContent = "Please enter your name or id first."; return; }
  index = 0;
  $("start").classList.add("hidden"); $("done").classList.add("hidden"); $("trial").classList.remove("hidden");
  show();
}

function csvField(v) {
  const s = String(v);
  return /[",\r\n]/.test(s) ? '"' + s.replace(/"/g, '""') + '"' : s;
}

window.votesCsv = function () {
  const rows = ["voter,pair,choice,time_ms"].concat(window.votes.map(
    (v) => [v.voter, v.pair, v.choice, v.time_ms].map(csvField).join(",")));
  return rows.join("\n") + "\n";
};

function download() {
  const blob = new Blob([window.votesCsv()], { type: "text/csv" });
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob);
  a.download = "votes-" + STUDY.id + ".csv";
  document.body.appendChild(a); a.click(); a.remove();
  setTimeout(() => URL.revokeObjectURL(a.href), 1000);
}

$("begin").addEventListener("click", begin);
$("voter").addEventListener("keydown", (e) => { if (e.key === "Enter") begin(); });
$("pick-left").addEventListener("click", () => vote("left"));
$("pick-right").addEventListener("click", () => vote("right"));
$("download").addEventListener("click", download);
$("next-voter").addEventListener("click", () => {
  $("voter").value = ""; $("done").classList.add("hidden"); $("start").classList.remove("hidden");
});
document.addEventListener("keydown", (e) => {
  if (e.target.tagName === "INPUT") return;
  if (e.key === "ArrowLeft" || e.key === "1") vote("left");
  if (e.key === "ArrowRight" || e.key === "2") vote("right");
});
save();
</script>
</body>
</html>
"""
