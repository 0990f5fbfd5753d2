// The rating page of `animgan study serve`: a rater opens the link the study's owner gave them
// (`animgan study invite`: the page's address with #token=...), then sees the reference and one
// motion to rate at a time, side by side in one Player (one clock, both looping), and answers two
// questions about it, each on a 1-5 scale (similarity to the reference, quality): both before the
// answer can be saved, and the two are posted as one.  The server decides what comes next (GET
// /api/next), so a reload or a new visit goes on where the rater stopped.  Clips are known by
// opaque ids only.
//
// The token names the rater: it is sent with every request in an Authorization header (never in
// a URL), and kept in this browser's storage so the page alone, opened again, goes on.
//
// document.body.dataset.state says where the page is (start, uninvited, loading, rating, saving,
// done, error); #rating's data-position and data-clip are the trial shown (tests and screenshots
// wait on them), its data-active the question keys 1-5 answer now.
import { Player } from "/static/player.js";

const TOKEN_KEY = "animgan-study-token";
const $ = (id) => document.getElementById(id);
const groups = () => [...document.querySelectorAll("fieldset.question-group")];
const chosen = (group) => group.querySelector("input.score:checked");
const clipCache = new Map();
let token = null;
let rater = null;
let player = null;
let trial = null;
let active = 0; // the question (index in groups()) that keys 1-5 answer

function setState(s) {
  document.body.dataset.state = s;
  for (const g of groups()) g.disabled = s !== "rating";
  showForm();
}

function showForm() {
  const on = document.body.dataset.state === "rating";
  const gs = groups();
  gs.forEach((g, i) => g.classList.toggle("active", on && i === active));
  $("save-button").disabled = !on || !gs.every(chosen); // both answers, or no saving
  $("rating").dataset.active = on ? gs[active].dataset.question : "";
}

function answered(i) {
  // the keys go on to the next question still open; with both answered they stay where the
  // rater last answered, so a second key press corrects that answer
  const open = groups().findIndex((g) => !chosen(g));
  active = open >= 0 ? open : i;
  showForm();
  say("");
}

function choose(value) {
  groups()[active].querySelector(`input.score[value="${value}"]`).checked = true;
  answered(active);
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
  $("answer-form").reset();
  active = 0;
  $("rating").dataset.position = String(trial.position);
  $("rating").dataset.clip = trial.clip;
  setState("rating");
}

async function save() {
  if (document.body.dataset.state !== "rating") return; // one answer per trial, none while saving
  const open = groups().findIndex((g) => !chosen(g));
  if (open >= 0) {
    active = open;
    showForm();
    say("Answer both questions first.");
    return;
  }
  const scores = Object.fromEntries(groups().map((g) => [g.dataset.question, parseInt(chosen(g).value, 10)]));
  setState("saving");
  try {
    await api("POST", "/api/answers", { clip: trial.clip, ...scores });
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
$("answer-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  save();
});
groups().forEach((g, i) => g.addEventListener("change", () => answered(i))); // a click or an arrow key
document.addEventListener("keydown", (ev) => {
  if (ev.target === $("name") || document.body.dataset.state !== "rating") return;
  if (ev.altKey || ev.ctrlKey || ev.metaKey) return; // the browser's shortcuts stay the browser's
  if (/^[1-5]$/.test(ev.key)) {
    ev.preventDefault();
    choose(ev.key);
  } else if (ev.key === "Enter" && !$("player").contains(ev.target)) {
    // (on the player's own buttons Enter is theirs)
    ev.preventDefault(); // no second submit from a focused button or radio
    save();
  }
});
// a link opened in the tab already showing the page changes only the fragment: no new page load
window.addEventListener("hashchange", () => {
  if (new URLSearchParams(location.hash.slice(1)).has("token")) fail(init);
});
setState("loading");
fail(init);
