// The rating page of `animgan study serve`: a rater enters a name, then sees the reference and one
// motion to rate at a time, side by side in one Player (one clock, both looping), and answers on
// a 1-5 scale.  The server decides what comes next (GET /api/next), so a reload or a new visit with
// the same name goes on where the rater stopped.  Clips are known by opaque ids only.
//
// document.body.dataset.state says where the page is (start, loading, rating, saving, done, error);
// #rating's data-position and data-clip are the trial shown (tests and screenshots wait on them).
import { Player } from "/static/player.js";

const NAME_KEY = "animgan-study-rater";
const $ = (id) => document.getElementById(id);
const buttons = () => [...document.querySelectorAll("button.score")];
const clipCache = new Map();
let rater = null;
let player = null;
let trial = null;

function setState(s) {
  document.body.dataset.state = s;
  const on = s === "rating";
  for (const b of buttons()) b.disabled = !on;
}

function say(text) {
  $("message").textContent = text || "";
}

async function api(method, url, body) {
  const init = { method, headers: {} };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const r = await fetch(url, init);
  const data = await r.json().catch(() => ({}));
  if (!r.ok) {
    const e = new Error(data.detail || r.statusText);
    e.status = r.status;
    throw e;
  }
  return data;
}

function clip(id) {
  // a reference is shown with each of its candidates: fetched once
  if (!clipCache.has(id)) clipCache.set(id, api("GET", "/api/clips/" + encodeURIComponent(id)));
  return clipCache.get(id);
}

function showProgress(done, total) {
  $("progress").hidden = false;
  $("progress-bar").max = total;
  $("progress-bar").value = done;
  $("progress-text").textContent = `${done} of ${total} rated`;
}

function show(section) {
  for (const id of ["start", "rating", "done"]) $(id).hidden = id !== section;
}

async function next() {
  setState("loading");
  const n = await api("GET", "/api/next?rater=" + encodeURIComponent(rater));
  showProgress(n.done, n.total);
  if (!n.trial) {
    if (player) player.pause();
    show("done");
    setState("done");
    return;
  }
  const [ref, cand] = await Promise.all([clip(n.trial.reference), clip(n.trial.clip)]);
  trial = n.trial;
  show("rating");
  if (!player) player = new Player($("player"), { layout: "side", loop: true, controls: true, height: 440 });
  player.setClips([ref, cand]);
  player.play();
  for (const b of buttons()) b.classList.remove("chosen");
  $("rating").dataset.position = String(trial.position);
  $("rating").dataset.clip = trial.clip;
  setState("rating");
}

async function answer(score) {
  if (document.body.dataset.state !== "rating") return; // one answer per trial, none while saving
  setState("saving");
  for (const b of buttons()) b.classList.toggle("chosen", b.dataset.score === String(score));
  try {
    await api("POST", "/api/answers", { rater, clip: trial.clip, score });
    say("");
  } catch (e) {
    // 409: answered already (another tab) or not this clip's turn: the server says what is next
    if (e.status !== 409) {
      say("Your answer was not saved: " + e.message);
      setState("rating");
      return;
    }
  }
  await fail(next);
}

async function fail(step) {
  try {
    await step();
  } catch (e) {
    say("Something went wrong: " + e.message + ". Reload the page to go on.");
    setState("error");
  }
}

async function start(ev) {
  ev.preventDefault();
  const name = $("name").value.trim();
  if (!name) return;
  setState("loading");
  try {
    const r = await api("POST", "/api/raters", { name });
    rater = r.rater;
    localStorage.setItem(NAME_KEY, rater);
    say(r.done > 0 && r.trial ? `Welcome back: ${r.done} of ${r.total} already rated.` : "");
  } catch (e) {
    say(e.message);
    setState("start");
    return;
  }
  await fail(next);
}

$("start-form").addEventListener("submit", start);
for (const b of buttons()) b.addEventListener("click", () => answer(parseInt(b.dataset.score, 10)));
document.addEventListener("keydown", (ev) => {
  if (ev.target instanceof HTMLInputElement) return;
  if (/^[1-5]$/.test(ev.key)) answer(parseInt(ev.key, 10));
});
$("name").value = localStorage.getItem(NAME_KEY) || "";
setState("start");
