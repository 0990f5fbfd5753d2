// The rating page of `animgan study serve`: a rater opens the link the study's owner gave them
// (`animgan study invite`: the page's address with #token=...), then sees the reference and one
// motion to rate at a time, side by side in one Player (one clock, both looping), and answers on
// a 1-5 scale.  The server decides what comes next (GET /api/next), so a reload or a new visit
// goes on where the rater stopped.  Clips are known by opaque ids only.
//
// The token names the rater: it is sent with every request in an Authorization header (never in
// a URL), and kept in this browser's storage so the page alone, opened again, goes on.
//
// document.body.dataset.state says where the page is (start, uninvited, loading, rating, saving,
// done, error); #rating's data-position and data-clip are the trial shown (tests and screenshots
// wait on them).
import { Player } from "/static/player.js";

const TOKEN_KEY = "animgan-study-token";
const $ = (id) => document.getElementById(id);
const buttons = () => [...document.querySelectorAll("button.score")];
const clipCache = new Map();
let token = null;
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
  const init = { method, headers: { Authorization: "Bearer " + token } };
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
  const n = await api("GET", "/api/next");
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
    await api("POST", "/api/answers", { clip: trial.clip, score });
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

function takeToken() {
  // the link's token is in the fragment, which no request carries (nor a Referer header); kept
  // for the next visit and taken out of the address bar, where it would be read over a shoulder
  const fromLink = new URLSearchParams(location.hash.slice(1)).get("token");
  if (fromLink) {
    localStorage.setItem(TOKEN_KEY, fromLink);
    history.replaceState(null, "", location.pathname + location.search);
  }
  return localStorage.getItem(TOKEN_KEY);
}

function uninvited(text) {
  $("name").value = "";
  $("name").disabled = $("start-button").disabled = true;
  say(text);
  setState("uninvited");
}

async function init() {
  token = takeToken();
  if (!token) return uninvited("This study is by invitation: open the link you were given.");
  const n = await api("GET", "/api/next").catch((e) => {
    if (e.status !== 401) throw e;
    return null;
  });
  if (!n) {
    localStorage.removeItem(TOKEN_KEY); // replaced by a newer link, or another study's
    return uninvited("This link no longer works: ask for a new one.");
  }
  rater = n.rater;
  $("name").value = rater; // the link's name, shown, not typed
  $("name").readOnly = true;
  $("name").disabled = $("start-button").disabled = false;
  say(n.done > 0 && n.trial ? `Welcome back: ${n.done} of ${n.total} already rated.` : "");
  setState("start");
}

async function start(ev) {
  ev.preventDefault();
  if (!rater || document.body.dataset.state !== "start") return;
  say("");
  await fail(next);
}

$("start-form").addEventListener("submit", start);
for (const b of buttons()) b.addEventListener("click", () => answer(parseInt(b.dataset.score, 10)));
document.addEventListener("keydown", (ev) => {
  if (ev.target instanceof HTMLInputElement) return;
  if (/^[1-5]$/.test(ev.key)) answer(parseInt(ev.key, 10));
});
// a link opened in the tab already showing the page changes only the fragment: no new page load
window.addEventListener("hashchange", () => {
  if (new URLSearchParams(location.hash.slice(1)).has("token")) fail(init);
});
setState("loading");
fail(init);
