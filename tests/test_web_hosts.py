"""Local servers answer only their own page (issue 30): both apps, served by waitress, refuse a
request naming another host (a DNS-rebinding page's Host) with a one-line 421 on every route of
their url_map, and answer their own names; the study rates only through a rater's invite link
(a token in the Authorization header), refusing a missing or wrong token the same way whatever
name is asked for, and one rater's token answers only as that rater; a study made before links
gets them by `study invite`; both commands warn on a bind beyond loopback."""

from __future__ import annotations

import secrets
import sqlite3

import pytest

pytest.importorskip("torch")
pytest.importorskip("flask")

from test_study_setup import SCHEMA_BEFORE_LINKS, answer_all, base_study, fresh_copy, request, rows, token_of  # noqa: E402

from animgan.cli import main  # noqa: E402
from animgan.web.study import design  # noqa: E402
from animgan.web.study.app import create_app as study_app  # noqa: E402
from animgan.web.study.store import Store  # noqa: E402
from animgan.web.viewer.app import create_app as viewer_app  # noqa: E402
from tests.browser import serving  # noqa: E402

COLUMNS = "rater, reference, method, clip, position, score, answered_at"


@pytest.fixture(scope="module")
def study_base(sample_corpus, tmp_path_factory):
    return base_study(sample_corpus, tmp_path_factory)


@pytest.fixture
def study_dir(study_base, tmp_path):
    return fresh_copy(study_base, tmp_path / "study")


def _viewer(study_base):
    """The viewer over the study's own build and STC run (so /api/runs/0/... exist)."""
    return viewer_app(study_base.parent / "ds", [study_base.parent / "stc"])


def _port(base: str) -> int:
    return int(base.rsplit(":", 1)[1])


def _every_route(app) -> list[tuple[str, str]]:
    """(method, path) of every rule of the app's url_map and every method it takes, arguments
    filled with 1 (a string or a number alike), and two paths no rule has."""
    adapter = app.url_map.bind("localhost")
    out = [("GET", "/no-such-page"), ("POST", "/api/no-such-api")]
    for rule in app.url_map.iter_rules():
        path = adapter.build(rule.endpoint, dict.fromkeys(rule.arguments, 1))
        out += [(m, path) for m in sorted(rule.methods or ())]
    return out


def _as(name: str, port: int) -> dict:
    return {"Host": f"{name}:{port}"}


def _header(headers, name: str) -> str | None:
    return {k.lower(): v for k, v in headers}.get(name)


def _assert_refused(status, body, headers, what) -> None:
    kind = _header(headers, "content-type") or ""
    assert status == 421, (what, status, body)
    assert kind.startswith("text/plain"), (what, kind)
    if what[0] != "HEAD":  # a HEAD answer has no body
        assert body.endswith(b"\n") and body.count(b"\n") == 1 and b"Traceback" not in body, (what, body)


@pytest.mark.parametrize("which", ["viewer", "study"])
def test_a_foreign_host_gets_421_on_every_route_and_the_own_names_get_through(which, study_base, study_dir):
    token = token_of(study_dir, "ann") if which == "study" else None
    app = _viewer(study_base) if which == "viewer" else study_app(study_dir)
    routes = _every_route(app)
    assert len(routes) >= (25 if which == "viewer" else 12), routes  # the enumeration is not empty
    with serving(app) as base:
        port = _port(base)
        clip = request(base, "GET", "/api/next", token=token)[1]["trial"]["clip"] if which == "study" else None
        body = {"clip": clip, "similarity": 3, "quality": 3} if which == "study" else {"reference": "x"}
        for method, path in routes:  # a rebinding page: its own name, this server's port
            got = request(
                base, method, path, body if method == "POST" else None, token=token, headers=_as("evil.example", port)
            )
            _assert_refused(*got, (method, path))
        for host in (
            "evil.example",
            f"localhost:{port + 1}",  # another port: another origin
            "localhost",  # no port is port 80
            f"127.0.0.1.evil.example:{port}",
            f"localhost.:{port}",
            f"localhost:{port}.evil.example",
            f"localhost:{port}@evil.example",
            f"[::2]:{port}",
        ):
            _assert_refused(*request(base, "GET", "/", headers={"Host": host}), ("GET", host))

        own = ["/", "/static/player.js", "/vendor/three/three.module.js"]
        own += ["/api/info", "/api/clips", "/api/runs/0"] if which == "viewer" else ["/api/next", f"/api/clips/{clip}"]
        for host in (f"127.0.0.1:{port}", f"localhost:{port}", f"[::1]:{port}", f"LOCALHOST:{port}"):
            for path in own:
                status, got, _ = request(base, "GET", path, token=token, headers={"Host": host})
                assert status == 200, (host, path, status, got)
        if which == "study":  # and a POST: the one answer stored is the own host's
            assert request(base, "POST", "/api/answers", body, token=token, headers=_as("localhost", port))[0] == 200
            assert [r[3] for r in rows(study_dir)] == [clip]


def test_the_hosts_follow_the_bind():
    from animgan.web.server import allowed_hosts, host_name

    loop = allowed_hosts("127.0.0.1")
    for host in ("127.0.0.1:8000", "localhost:8000", "[::1]:8000", "Localhost:8000"):
        assert loop.allows(host, 8000), host
    assert loop.allows("localhost", 80)  # werkzeug's request.host drops ":80"; a browser leaves it out
    for host in ("localhost", "localhost:8001", "evil.example:8000", "127.0.0.2:8000", "", "localhost:x"):
        assert not loop.allows(host, 8000), host
    assert allowed_hosts("::1") == allowed_hosts("localhost") == loop
    named = allowed_hosts("study.lab.example", ["Proxy.Example"])
    assert named.allows("study.lab.example:8000", 8000) and named.allows("proxy.example:8000", 8000)
    assert not named.allows("localhost:8000", 8000) and not named.allows("192.168.1.5:8000", 8000)
    address = allowed_hosts("192.168.1.5")
    assert address.allows("192.168.1.5:8000", 8000) and not address.allows("10.0.0.1:8000", 8000)
    wild = allowed_hosts("0.0.0.0")  # the names it is reached by are not known: any address, no other name
    for host in ("192.168.1.5:8000", "[fe80::1]:8000", "localhost:8000"):
        assert wild.allows(host, 8000), host
    assert not wild.allows("evil.example:8000", 8000)
    assert allowed_hosts("::").any_address and not loop.any_address
    assert "127.0.0.1:8000" in loop.refusal(8000) and "\n" not in loop.refusal(8000).rstrip("\n")
    for bad in ("proxy.example:8080", "a_b", "http://x", ""):
        with pytest.raises(ValueError):
            host_name(bad)


def test_the_study_refuses_a_missing_or_wrong_token_alike(study_dir):
    token = token_of(study_dir, "ann")
    with serving(study_app(study_dir)) as base:
        clip = request(base, "GET", "/api/next", token=token)[1]["trial"]["clip"]
        before = rows(study_dir), Store(study_dir / design.ANSWERS_FILE).raters()
        wrong = [
            {},
            {"Authorization": "Bearer " + secrets.token_urlsafe(32)},
            {"Authorization": "Bearer " + token[:-1] + ("A" if token[-1] != "A" else "B")},
            {"Authorization": "Bearer " + token.upper()},
            {"Authorization": "Bearer "},
            {"Authorization": "Basic " + token},  # another scheme
            {"Authorization": token},
            {"Cookie": "token=" + token},
        ]
        answers = []
        for headers in wrong:
            for path in ("/api/next", "/api/next?rater=ann", "/api/next?rater=nobody", f"/api/next?token={token}"):
                status, got, hdrs = request(base, "GET", path, headers=headers)
                answers.append((status, got, _header(hdrs, "www-authenticate")))
            for body in ({"clip": clip, "score": 3}, {"rater": "ann", "clip": clip, "score": 3}):
                status, got, hdrs = request(base, "POST", "/api/answers", body, headers=headers)
                answers.append((status, got, _header(hdrs, "www-authenticate")))
            status, got, hdrs = request(base, "GET", f"/api/clips/{clip}", headers=headers)
            answers.append((status, got, _header(hdrs, "www-authenticate")))
        assert answers[0][0] == 401 and answers[0][2] == "Bearer" and "link" in answers[0][1]["detail"]
        assert all(a == answers[0] for a in answers), {str(a) for a in answers}  # one answer: no name told apart
        # a cross-site form or text/plain post carries no token (and JSON alone is taken)
        for kind, raw in [("text/plain", b'{"clip": "x", "score": 3}'), ("application/x-www-form-urlencoded", b"s=3")]:
            assert request(base, "POST", "/api/answers", raw=raw, headers={"Content-Type": kind})[0] == 401
            assert request(base, "POST", "/api/answers", raw=raw, headers={"Content-Type": kind}, token=token)[0] == 415
        # no one registers by name alone
        assert request(base, "POST", "/api/raters", {"name": "eve"})[0] == 404
        assert (rows(study_dir), Store(study_dir / design.ANSWERS_FILE).raters()) == before == ([], ["ann"])


def test_a_rater_s_token_answers_only_as_that_rater(study_dir):
    ann, bob = token_of(study_dir, "ann"), token_of(study_dir, "bob")
    with serving(study_app(study_dir)) as base:
        mine = answer_all(base, ann, limit=2)
        bobs = request(base, "GET", "/api/next", token=bob)[1]
        assert bobs["rater"] == "bob" and bobs["done"] == 0
        nxt = bobs["trial"]["clip"]
        assert request(base, "POST", "/api/answers", {"rater": "bob", "clip": nxt, "score": 5}, token=ann)[0] == 400
        assert request(base, "POST", "/api/answers", {"clip": nxt, "similarity": 5, "quality": 5}, token=ann)[0] in (
            409,
            200,
        )
        assert request(base, "GET", "/api/next", token=bob)[1]["done"] == 0  # bob's answers are bob's alone
        assert {r[0] for r in rows(study_dir)} == {"ann"}

        again = token_of(study_dir, "ann")  # a new link for ann: the old one is dead, her answers kept
        assert request(base, "GET", "/api/next", token=ann)[0] == 401
        resumed = request(base, "GET", "/api/next", token=again)[1]
        assert resumed["rater"] == "ann" and resumed["done"] >= len(mine)
    stored = Store(study_dir / design.ANSWERS_FILE)
    assert stored.raters() == ["ann", "bob"]
    with sqlite3.connect(study_dir / design.ANSWERS_FILE) as db:
        hashes = [r[0] for r in db.execute("SELECT token_hash FROM raters ORDER BY id")]
    assert all(len(h) == 64 for h in hashes) and again not in hashes and bob not in hashes  # SHA-256, not tokens


def test_a_study_from_before_links_gets_them_by_invite(study_dir, capsys):
    trials = design.load(study_dir).trials(0)
    with sqlite3.connect(study_dir / design.ANSWERS_FILE) as db:  # served before links: ann answered two
        db.executescript(SCHEMA_BEFORE_LINKS)
        db.execute("INSERT INTO raters (name, registered) VALUES ('ann', 't')")
        for t in trials[:2]:
            row = ("ann", t.reference.seq_id, t.candidate.method, t.candidate.clip, t.position, 4, "t")
            db.execute(f"INSERT INTO answers ({COLUMNS}) VALUES (?, ?, ?, ?, ?, ?, ?)", row)
    with serving(study_app(study_dir)) as base:  # opens the old file as it is
        assert request(base, "GET", "/api/next?rater=ann")[0] == 401  # a name no longer opens it
        assert main(["study", "invite", str(study_dir), "--rater", "ann", "--rater", "cy", "--url", base + "/"]) == 0
        out = capsys.readouterr().out.splitlines()
        assert out[0].startswith(f"ann: {base}/#token=") and "a rater already" in out[0]
        assert out[1].startswith(f"cy: {base}/#token=") and "already" not in out[1]
        token = out[0].split("#token=")[1].split()[0]
        nxt = request(base, "GET", "/api/next", token=token)[1]
        assert nxt["rater"] == "ann" and nxt["done"] == 2 and nxt["trial"]["clip"] == trials[2].candidate.clip
        assert len(answer_all(base, token)) == len(trials) - 2
    assert [r[3] for r in rows(study_dir)] == [t.candidate.clip for t in trials]
    assert main(["study", "invite", str(study_dir), "--rater", "x\x00"]) == 2
    assert main(["study", "invite", str(study_dir), "--rater", "dan", "--url", "ftp://x/"]) == 2
    assert main(["study", "invite", str(study_dir.parent), "--rater", "dan"]) == 2  # not a study
    assert Store(study_dir / design.ANSWERS_FILE).raters() == ["ann", "cy"]


class _NoServer:
    """Stands in for waitress's server: nothing is bound, run() returns at once."""

    effective_port = 8000
    made: list = []

    def __init__(self, app, host, port, **kw):
        self.made.append((app, host))

    def run(self) -> None:
        pass

    def close(self) -> None:
        pass


def test_both_commands_warn_on_a_bind_beyond_loopback(study_base, study_dir, monkeypatch, capsys):
    import waitress

    monkeypatch.setattr(waitress, "create_server", _NoServer)
    commands = {
        "animgan view": ["view", str(study_base.parent / "ds")],
        "study": ["study", "serve", str(study_dir)],
    }
    for what, argv in commands.items():
        assert main([*argv, "--host", "0.0.0.0"]) == 0
        err = capsys.readouterr().err
        assert f"{what}: listening on 0.0.0.0: anyone who can reach it" in err, err
        assert main(argv) == 0  # the default 127.0.0.1: no warning
        assert "listening on" not in capsys.readouterr().err
    for argv in commands.values():
        assert main([*argv, "--host", "0.0.0.0", "--allow-host", "rate.example"]) == 0
        hosts = _NoServer.made[-1][0].config["ANIMGAN_HOSTS"]
        assert hosts.any_address and hosts.allows("rate.example:8000", 8000)
        assert main([*argv, "--allow-host", "rate.example:80"]) == 2  # a port is --port's
        assert "not a host name" in capsys.readouterr().err
