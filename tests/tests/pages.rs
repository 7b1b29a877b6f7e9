//! The pages people look at, opened in headless Chromium: `report.html` of a scripted comparison (every
//! figure laid out with a non-zero size, the activity sequences there, the judge's heatmap), and the live
//! page of `d2a watch` during a scripted run (its feed grows while the page is open) and after it; and how
//! `d2a judge` and `d2a report` carry on past an answer of the evaluator's that is out of format.
//! Screenshots are kept under `target/test-artefacts/`. Chromium is required: without it these tests fail
//! (CI installs Debian's `chromium`).

use serde_json::Value;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use test_support::procs::{bin_dir, d2a, free_endpoint, spawn_logged, KillOnDrop};
use test_support::scripted_llm::ScriptedLlm;

const SCENARIO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml");

fn chromium() -> PathBuf {
    let path = PathBuf::from("/usr/bin/chromium");
    assert!(
        path.exists(),
        "headless Chromium is missing at {}: install Debian's `chromium` (apt-get install chromium; .ci/run does)",
        path.display()
    );
    path
}

/// Where screenshots are kept: `target/test-artefacts/`.
fn artefacts() -> PathBuf {
    let dir = bin_dir().parent().expect("target/").join("test-artefacts");
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs Chromium headless on `url` with `extra` flags and a fresh profile; returns its stdout, or None when
/// the browser was still busy after `limit` (it is killed then).
fn browse(url: &str, extra: &[&str], limit: Duration) -> Option<String> {
    let profile = tempfile::tempdir().unwrap();
    let mut child = Command::new(chromium())
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .args(extra)
        .arg(url)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("start chromium");
    let mut stdout = child.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut stdout, &mut s).ok();
        s
    });
    let deadline = Instant::now() + limit;
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            eprintln!("chromium did not finish with {url} within {limit:?}");
            return None;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    Some(reader.join().unwrap())
}

/// The page's DOM once its scripts ran, with a screenshot of that same page saved under the artefacts as
/// `name` (checked to be written); None when the browser hung past `limit`.
fn try_dom_and_screenshot(url: &str, name: &str, size: &str, limit: Duration) -> Option<String> {
    let path = artefacts().join(name);
    let _ = std::fs::remove_file(&path);
    let shot = format!("--screenshot={}", path.display());
    let dom =
        browse(url, &["--virtual-time-budget=3000", &format!("--window-size={size}"), &shot, "--dump-dom"], limit)?;
    let len = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    assert!(len > 1000, "screenshot {} missing or empty", path.display());
    Some(dom)
}

/// [`try_dom_and_screenshot`], which must finish within a minute.
fn dom_and_screenshot(url: &str, name: &str, size: &str) -> String {
    try_dom_and_screenshot(url, name, size, Duration::from_secs(60))
        .unwrap_or_else(|| panic!("chromium did not finish with {url} within a minute"))
}

/// The value of `attr="..."` on the element whose opening tag contains `marker`.
fn attr(dom: &str, marker: &str, attr: &str) -> Option<String> {
    let at = dom.find(marker)?;
    // The tag's own '<' when the marker starts the tag.
    let start = dom[..at + 1].rfind('<')?;
    let tag = &dom[start..start + dom[start..].find('>')?];
    let key = format!("{attr}=\"");
    let from = tag.find(&key)? + key.len();
    Some(tag[from..from + tag[from..].find('"')?].to_owned())
}

/// `d2a ARGS`, which must succeed; its stdout.
fn d2a_ok(args: &[&str]) -> String {
    test_support::experiments::d2a_ok(args).0
}

#[test]
fn the_report_of_a_comparison_shows_every_figure_the_sequences_and_the_heatmap() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let dir = test_support::experiments::comparison(&llm, out.path());
    let dir_s = dir.display().to_string();
    let judge_llm = ["--judge-llm", "openai", "--judge-base-url", llm.url()];

    let judged = d2a_ok(&[&["judge", &dir_s, "-k", "4", "--mark-failed"][..], &judge_llm].concat());
    let results: Value = serde_json::from_slice(&std::fs::read(judged.trim()).unwrap()).unwrap();
    let pairs = results["pairs"].as_array().unwrap();
    assert_eq!(pairs.len(), 1, "one pair: d2a and llmob in fixed-12");
    let p = &pairs[0];
    assert_eq!((p["a"].as_str(), p["b"].as_str(), p["comparisons"].as_u64()), (Some("d2a"), Some("llmob"), Some(4)));
    // The double's judge prefers the sequence without failed steps wherever it is shown (so the marks are
    // asked for; the paper's form, the default, has none); LLMob's first plan needs a swimming pool the party
    // lacks. Half the comparisons showed llmob first, and still d2a wins all. The rewrite is the default.
    let comparisons = results["comparisons"].as_array().unwrap();
    assert_eq!(comparisons.iter().filter(|c| c["swapped"] == true).count(), 2);
    assert_eq!((p["a_wins"].as_u64(), p["ties"].as_u64(), p["b_wins"].as_u64()), (Some(4), Some(0), Some(0)));
    let rewritten = &results["players"]["fixed-12"]["d2a"][0]["rewritten"];
    assert!(rewritten[0].as_str().unwrap().starts_with("[09:00 AM - 09:20 AM]: REWRITTEN:"), "{rewritten}");

    let html_path = PathBuf::from(d2a_ok(&[&["report", &dir_s][..], &judge_llm].concat()).trim());
    assert_eq!(html_path, dir.join("report.html"));
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(md.contains("[09:00 AM - 09:20 AM]: "), "the activity sequence in the paper's form:\n{md}");
    // The category table: d2a's first action is with Charlie, so Socializing counts at least one action.
    let row = md.lines().find(|l| l.starts_with("| d2a | ") && l.split('|').count() == 10).expect("d2a's category row");
    let socializing: u32 = row.split('|').nth(4).unwrap().trim().parse().unwrap();
    assert!(socializing >= 1, "{row}");
    // Each table in report.md follows the figure it goes with, named with its setting.
    let table_at = md.find(row).unwrap();
    let figure_at = md.find("_Figure categories (fixed-12): ").expect("the category figure, with its setting");
    assert!(
        figure_at < table_at && !md[figure_at + 1..table_at].contains("_Figure "),
        "the figure just before its table:\n{md}"
    );
    assert!(md.contains("| d2a | llmob | 4 | 4 | 0 | 0 | 1.00 | 0.00 | 0.00 | 0 |"), "the judge's numbers:\n{md}");

    let url = format!("file://{}", html_path.display());
    let page = dom_and_screenshot(&url, "report.png", "1000,7000");
    let html = std::fs::read_to_string(&html_path).unwrap();
    let figures = html.matches("<figure class=\"figure\"").count();
    // Total and per-dimension dissatisfaction, desires of each kind, categories, heatmap.
    assert!(figures >= 6, "{figures} figures");
    assert_eq!(attr(&page, "id=\"figure-sizes\"", "data-done").as_deref(), Some("yes"), "the page's script ran");
    assert_eq!(attr(&page, "id=\"figure-sizes\"", "data-count"), Some(figures.to_string()));
    let sizes = &page[page.find("id=\"figure-sizes\"").unwrap()..];
    let sizes = &sizes[sizes.find('>').unwrap() + 1..sizes.find("</pre>").unwrap()];
    assert_eq!(sizes.lines().count(), figures);
    for line in sizes.lines() {
        let (name, size) = line.rsplit_once('=').unwrap();
        let (w, h) = size.split_once('x').unwrap();
        let (w, h): (u32, u32) = (w.parse().unwrap(), h.parse().unwrap());
        assert!(w > 100 && h > 100, "figure {name} is {w}x{h}");
    }
    assert!(page.contains("<pre class=\"activity\">[09:00 AM - 09:20 AM]: "), "the activity sequence is on the page");
    assert!(page.contains("data-figure=\"heatmap (fixed-12)\""));
    // The experiment, its judge.json and its report stay as artefacts (cache and journals left out).
    let kept = artefacts().join("comparison");
    let _ = std::fs::remove_dir_all(&kept);
    copy_results(&dir, &kept);
}

#[test]
fn an_unusable_verdict_or_categorisation_is_left_out_said_so_and_asked_again_by_a_rerun() {
    use test_support::scripted_llm::Fault;
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let dir = test_support::experiments::comparison(&llm, out.path());
    let dir_s = dir.display().to_string();
    // One call at a time, so the double's bad answers meet a first ask and its re-ask: comparisons 0 and 1.
    let judge_llm = ["--judge-llm", "openai", "--judge-base-url", llm.url(), "--judge-concurrency", "1"];
    llm.inject_for("judge", (0..4).map(|_| Fault::BadContent));
    // With the failure marks, which the double's judge reads (d2a wins every comparison it makes).
    let output =
        d2a().args([&["judge", &dir_s, "-k", "4", "--mark-failed"][..], &judge_llm].concat()).output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "the judge finishes past unusable verdicts:\n{stderr}");
    assert!(stderr.contains("2 of 4 comparisons left out"), "{stderr}");
    let results: Value = serde_json::from_slice(&std::fs::read(dir.join("judge.json")).unwrap()).unwrap();
    let p = &results["pairs"][0];
    assert_eq!((p["comparisons"].as_u64(), p["unusable"].as_u64()), (Some(2), Some(2)), "{p}");
    assert_eq!(p["a_win_rate"].as_f64(), Some(1.0), "rates over the comparisons made: {p}");
    let gaps: Vec<u64> = results["unusable"].as_array().unwrap().iter().map(|u| u["k"].as_u64().unwrap()).collect();
    assert_eq!(gaps, vec![0, 1]);
    assert_eq!(results["comparisons"].as_array().unwrap().len(), 2);

    // A rerun asks the two again (their bad answers were not cached) and the others come from the cache.
    let judged_before = llm.seen().iter().filter(|s| s.schema == "judge").count();
    d2a_ok(&[&["judge", &dir_s, "-k", "4", "--mark-failed"][..], &judge_llm].concat());
    assert_eq!(llm.seen().iter().filter(|s| s.schema == "judge").count(), judged_before + 2);
    let results: Value = serde_json::from_slice(&std::fs::read(dir.join("judge.json")).unwrap()).unwrap();
    assert_eq!(
        (results["pairs"][0]["comparisons"].as_u64(), results["pairs"][0]["unusable"].as_u64()),
        (Some(4), Some(0))
    );

    // The first action's categories are unusable twice: the report is written, with that action left out.
    llm.inject_for("action_categories", (0..2).map(|_| Fault::BadContent));
    d2a_ok(&[&["report", &dir_s][..], &judge_llm].concat());
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    let said = md.lines().find(|l| l.contains("distinct actions are left out")).unwrap_or_else(|| panic!("{md}"));
    assert!(said.starts_with("1 of "), "{said}");
    assert!(md.contains("| d2a | llmob | 4 | 4 | 0 | 0 | 1.00 | 0.00 | 0.00 | 0 |"), "the judge's numbers:\n{md}");

    // With every verdict unusable there is nothing to count: an error, and the last judge.json stays.
    llm.inject_for("judge", (0..8).map(|_| Fault::BadContent));
    let output = d2a().args([&["judge", &dir_s, "-k", "4", "--seed", "7"][..], &judge_llm].concat()).output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "nothing judged is a failure:\n{stderr}");
    assert!(stderr.contains("unusable in all 4 comparisons"), "{stderr}");
    let kept: Value = serde_json::from_slice(&std::fs::read(dir.join("judge.json")).unwrap()).unwrap();
    assert_eq!(kept["pairs"][0]["comparisons"].as_u64(), Some(4), "the last results are kept");
}

/// Copies the traces, metadata and results below `from` to `to`, leaving caches, journals and logs.
fn copy_results(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let name = entry.file_name();
        let path = entry.path();
        if path.is_dir() {
            if !["cache", "agents", "logs"].contains(&name.to_str().unwrap_or("")) {
                copy_results(&path, &to.join(&name));
            }
        } else if [".jsonl", ".json", ".html", ".md"].iter().any(|ext| name.to_string_lossy().ends_with(ext)) {
            std::fs::copy(&path, to.join(&name)).unwrap();
        }
    }
}

/// Reads the first stdout line of a child (the page's address `d2a watch` prints).
fn first_line(child: &mut KillOnDrop) -> String {
    let stdout = child.0.stdout.take().expect("piped stdout");
    let mut line = String::new();
    BufReader::new(stdout).read_line(&mut line).unwrap();
    line.trim().to_owned()
}

/// `d2a watch` with its stderr copied to `log`.
fn watch(args: &[&str], log: &Path) -> (KillOnDrop, String) {
    let (child, url, _pages) = watch_signalling(args, log);
    (child, url)
}

fn steps_on(page: &str) -> (u32, u32) {
    let n = |a: &str| attr(page, "<body", a).and_then(|v| v.parse().ok()).unwrap_or(0);
    (n("data-steps-at-live"), n("data-steps"))
}

/// `d2a watch` with its stderr copied to `log`, and a signal each time a page subscribes to its live
/// updates (the line it logs then): how a test knows a page is open before it lets the run move.
fn watch_signalling(args: &[&str], log: &Path) -> (KillOnDrop, String, std::sync::mpsc::Receiver<()>) {
    let mut command = d2a();
    command.arg("watch").args(args).args(["--port", "0"]).stdout(Stdio::piped()).stderr(Stdio::piped());
    let mut child = KillOnDrop(command.spawn().unwrap());
    let stderr = child.0.stderr.take().expect("piped stderr");
    let (subscribed, pages) = std::sync::mpsc::channel();
    let mut file = std::fs::File::create(log).unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = writeln!(file, "{line}");
            if line.contains("a page subscribed to live updates") {
                let _ = subscribed.send(());
            }
        }
    });
    let url = first_line(&mut child);
    assert!(url.starts_with("http://127.0.0.1:"), "d2a watch printed {url:?}; see {}", log.display());
    (child, url, pages)
}

#[test]
fn the_watch_page_grows_its_feed_as_steps_happen_and_shows_a_finished_run() {
    // The double holds every model call until a page is open and subscribed, then lets the run go on for
    // about three steps, within the page's live window (10 s), then holds it again: the page sees
    // steps arrive however slowly the browser starts on a busy machine, and a browser that hangs (it is
    // killed after 40 s) costs the run only those steps.
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(200));
    llm.hold();
    let out = tempfile::tempdir().unwrap();
    let endpoint = free_endpoint();
    let mut run = spawn_logged(
        d2a()
            .args(["run", SCENARIO, "--steps", "12", "--seed", "3", "--run-id", "live", "--out"])
            .arg(out.path())
            .args(["--llm", "openai", "--base-url", llm.url(), "--listen", &endpoint]),
        &out.path().join("run.log"),
    );
    let (watcher, url, pages) =
        watch_signalling(&["--run", "live", "--connect", &endpoint], &out.path().join("watch.log"));

    // The page's event stream, read as the page reads it: the history, the live marker, then a step that
    // happens while it is open (the run is held until the stream is live).
    let address = url.trim_start_matches("http://").trim_end_matches('/').to_owned();
    let mut stream = std::net::TcpStream::connect(&address).unwrap();
    stream.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    // HTTP/1.0: the answer comes unchunked, its lines as the page gets them.
    write!(stream, "GET /events HTTP/1.0\r\nHost: {address}\r\nAccept: text/event-stream\r\n\r\n").unwrap();
    let mut lines = BufReader::new(stream).lines().map_while(Result::ok);
    assert!(lines.any(|l| l.contains(r#""type":"live""#)), "the stream never went live");
    llm.release();
    let step = lines.find(|l| l.starts_with("data:") && l.contains(r#""type":"step""#));
    llm.hold();
    assert!(step.is_some(), "no step arrived on the live stream");
    drop(lines);

    // The page in a browser: the same stream drawn. A headless browser on a live page sometimes hangs under
    // load (it is killed after 40 s); the run is held while a page opens and released for about three
    // steps once it has subscribed, so a hang costs the run only those. Two hangs in a row fail the test:
    // the page's drawing of live steps is checked every time.
    let mut grown = None;
    for _ in 0..2 {
        while pages.try_recv().is_ok() {}
        let page_url = format!("{url}?for=10000");
        let (done, browsed) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let _ =
                done.send(try_dom_and_screenshot(&page_url, "watch-live.png", "1200,1000", Duration::from_secs(40)));
        });
        if pages.recv_timeout(Duration::from_secs(40)).is_err() {
            let _ = browsed.recv();
            continue;
        }
        // Released for 130 calls (a step makes 43-64, about 2 s at 200 ms a call), then held again.
        let served = llm.served();
        llm.release();
        llm.wait_served(served + 130, Duration::from_secs(20));
        llm.hold();
        let page = browsed.recv().ok().flatten().unwrap_or_default();
        let (at_live, steps) = steps_on(&page);
        if steps > at_live && attr(&page, "<body", "data-finished").is_none() {
            grown = Some(page);
            break;
        }
        assert!(
            run.0.try_wait().unwrap().is_none(),
            "the run ended before a page saw its feed grow; last page:\n{page}"
        );
    }
    llm.release();
    let grown = grown.expect("two browsers in a row hung on the live page or saw no step arrive");
    assert!(attr(&grown, "<body", "data-growth").unwrap().contains(','), "the feed grew one step at a time");
    assert!(grown.contains("class=\"gauge\""), "Alice's gauges are shown");
    assert!(grown.contains("<b>Alice</b>: "), "the feed names who did what");
    let calls = &grown[grown.find("id=\"calls\">").unwrap() + 11..];
    let calls: u64 = calls[..calls.find('<').unwrap()].parse().unwrap();
    assert!(calls > 0, "model calls so far");

    let status = run.0.wait().unwrap();
    assert!(status.success(), "the run failed; see {}", out.path().join("run.log").display());
    drop(watcher);

    // The finished run, from its trace: all twelve steps, marked finished.
    let (_finished_watch, url) =
        watch(&["--run-dir", out.path().join("live").to_str().unwrap()], &out.path().join("watch2.log"));
    let page = dom_and_screenshot(&url, "watch-finished.png", "1200,1000");
    assert_eq!(steps_on(&page).1, 12, "{page}");
    assert_eq!(attr(&page, "<body", "data-finished").as_deref(), Some("yes"));
    let curve_points: u32 = attr(&page, "id=\"curve\"", "data-points").unwrap().parse().unwrap();
    assert_eq!(curve_points, 13, "Alice's dissatisfaction: delta^0 and twelve steps");

    // The report of a plain run: one curve group (Alice as d2a), delta^0 first, her sequence.
    let run_dir = out.path().join("live");
    d2a_ok(&["report", run_dir.to_str().unwrap(), "--no-categories"]);
    let md = std::fs::read_to_string(run_dir.join("report.md")).unwrap();
    let first = trace_first_alice(&run_dir);
    let d0 = first["initial_dissatisfaction"].as_f64().unwrap();
    assert!(md.contains(&format!("| d2a | {d0:.2} |")), "the curve starts at delta^0 = {d0}:\n{md}");
    assert!(md.contains("### Alice as d2a, live") && md.contains("[10:40 AM - 11:00 AM]: "), "{md}");
}

fn trace_first_alice(run_dir: &Path) -> Value {
    let text = std::fs::read_to_string(run_dir.join("trace.jsonl")).unwrap();
    text.lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .find(|r| r["agent"] == "Alice" && r["step"] == 1)
        .unwrap()
}

#[test]
fn a_malformed_trace_line_is_reported_with_its_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("r1");
    std::fs::create_dir_all(&run).unwrap();
    let good = r#"{"run":"r1","step":1,"agent":"Alice","kind":"d2a","start":"09:00 AM","end":"09:20 AM","action":"eat","llm":{}}"#;
    std::fs::write(run.join("trace.jsonl"), format!("{good}\n{{\"step\": \"two\"}}\n")).unwrap();
    let output = d2a().args(["report", dir.path().to_str().unwrap(), "--no-categories"]).output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(stderr.contains(&format!("{}:2: not a trace record", run.join("trace.jsonl").display())), "{stderr}");
    assert!(!dir.path().join("report.html").exists(), "no half report");
}

/// The README's headless command for a live page (the `--dump-dom` one), as written there.
fn readme_dump_command() -> String {
    let readme = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../README.md")).unwrap();
    readme
        .lines()
        .find(|l| l.starts_with("chromium --headless") && l.contains("--dump-dom"))
        .expect("the README's headless recipe for the live page")
        .to_owned()
}

/// Runs the README's `--dump-dom` command as written (only the port changed to `url`'s) in a directory of
/// its own, with a fresh home (Chromium's profile); the page it wrote, or None if it was still busy after
/// `limit` (then killed).
fn readme_dump(url: &str, limit: Duration) -> Option<String> {
    let command = readme_dump_command().replace("http://127.0.0.1:8737/", url);
    let dir = tempfile::tempdir().unwrap();
    let mut child = KillOnDrop(
        Command::new("sh")
            .args(["-c", &command])
            .current_dir(dir.path())
            .env("HOME", dir.path())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let deadline = Instant::now() + limit;
    while child.0.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            return None;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    Some(std::fs::read_to_string(dir.path().join("page.html")).unwrap_or_default())
}

/// The steps of the page's feed, in its order.
fn feed_steps(page: &str) -> Vec<u32> {
    page.split("<li data-step=\"").skip(1).filter_map(|s| s.split('"').next()?.parse().ok()).collect()
}

#[test]
fn the_readme_command_on_a_page_opened_at_step_5_finds_every_step_once_and_a_finished_run_too() {
    chromium();
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(20));
    let out = tempfile::tempdir().unwrap();
    let endpoint = free_endpoint();
    let mut run = KillOnDrop(
        d2a()
            .args(["run", SCENARIO, "--steps", "12", "--seed", "4", "--run-id", "late", "--out"])
            .arg(out.path())
            .args(["--llm", "openai", "--base-url", llm.url(), "--listen", &endpoint])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let lines = test_support::procs::stderr_lines(run.0.stderr.take().unwrap());
    // Held as step 5 begins, the run stays in it (no step resolves without the model) while the page opens.
    test_support::procs::wait_for_line(&lines, "step 5/12 begins");
    llm.hold();
    std::thread::spawn(move || for _ in lines.iter() {});
    let run_dir = out.path().join("late");
    let (_watcher, url, pages) =
        watch_signalling(&["--run-dir", run_dir.to_str().unwrap()], &out.path().join("watch.log"));
    let page_url = url.clone();
    let (done, browsed) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = done.send(readme_dump(&page_url, Duration::from_secs(240)));
    });
    pages.recv_timeout(Duration::from_secs(120)).expect("the README's command never opened the page");
    llm.release();
    let page = browsed.recv().unwrap().expect("the README's command did not finish once the run had");
    assert!(run.0.wait().unwrap().success(), "the run failed");
    assert_eq!(feed_steps(&page), (1..=12).collect::<Vec<u32>>(), "every step once, in order:\n{page}");
    assert_eq!(attr(&page, "<body", "data-finished").as_deref(), Some("yes"), "the page saw the end");
    let at_open: u32 = attr(&page, "<body", "data-steps-at-live").unwrap().parse().unwrap();
    assert!(
        (1..=4).contains(&at_open),
        "opened in step 5, the page's text held the trace's steps (up to 4): {at_open}"
    );
    assert!(page.contains("of 12"), "the run's own step count");
    assert_eq!(attr(&page, "id=\"curve\"", "data-max-x").as_deref(), Some("12"), "no x label past the run's steps");
    assert!(page.contains("<span id=\"gm\"></span>"), "a finished run shows no live GM");
    assert!(page.contains(">step (0: the initial values)<") && page.contains(">dissatisfaction<"), "axis titles");
    assert!(page.contains("title=\"lower is better\"") && page.contains("title=\"higher is better\""), "gauge ways");
    let history: Value = serde_json::from_str(&http_get(&format!("{url}history.json"))).expect("history.json is JSON");
    let told: Vec<u64> = history
        .as_array()
        .unwrap()
        .iter()
        .filter(|u| u["type"] == "step" && u["finished"] != true)
        .map(|u| u["step"].as_u64().unwrap())
        .collect();
    assert_eq!(told, (1..=12).collect::<Vec<u64>>(), "the hub told each step once");

    // The finished run, opened afterwards with the same command: complete at once, from the trace.
    let (_finished, url, _) =
        watch_signalling(&["--run-dir", run_dir.to_str().unwrap()], &out.path().join("watch2.log"));
    let page = readme_dump(&url, Duration::from_secs(120)).expect("the README's command on a finished run");
    assert_eq!(feed_steps(&page), (1..=12).collect::<Vec<u32>>(), "{page}");
    assert_eq!(attr(&page, "<body", "data-finished").as_deref(), Some("yes"));
    // And its screenshot, to look at.
    dom_and_screenshot(&format!("{url}?for=3000"), "watch-readme-finished.png", "1200,1000");
}

/// The body of a GET to `url` (a plain HTTP/1.0 request, as the page's server answers it).
fn http_get(url: &str) -> String {
    let rest = url.trim_start_matches("http://");
    let (address, path) = rest.split_at(rest.find('/').unwrap());
    let mut stream = std::net::TcpStream::connect(address).unwrap();
    write!(stream, "GET {path} HTTP/1.0\r\nHost: {address}\r\n\r\n").unwrap();
    let mut text = String::new();
    std::io::Read::read_to_string(&mut stream, &mut text).unwrap();
    text.split_once("\r\n\r\n").map(|(_, body)| body.to_owned()).unwrap_or_default()
}

/// The specs of `experiments/` cut down for the double: the outdoor party everywhere (the double plays
/// it), D2A and ReAct where a spec compares the four kinds; every variant, setting and paper item kept.
fn small_specs(into: &Path) {
    let real = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
    let mut names = Vec::new();
    for entry in std::fs::read_dir(&real).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let text = std::fs::read_to_string(&path).unwrap();
            let small: Vec<String> = text
                .lines()
                .map(|l| {
                    if l.starts_with("scenario = ") {
                        format!("scenario = {SCENARIO:?}")
                    } else if l.starts_with("kinds = ") && l.contains("react") {
                        "kinds = [\"d2a\", \"react\"]".to_owned()
                    } else {
                        l.to_owned()
                    }
                })
                .collect();
            std::fs::write(into.join(path.file_name().unwrap()), small.join("\n")).unwrap();
            names.push(path.file_stem().unwrap().to_string_lossy().into_owned());
        }
    }
    names.sort();
    assert_eq!(names, ["ablations", "outdoor", "paper", "random-house"], "the paper's four specs");
}

/// The paper item ids the specs name (`id = "..."` lines).
fn paper_ids(specs: &Path) -> Vec<String> {
    let mut ids = Vec::new();
    for entry in std::fs::read_dir(specs).unwrap() {
        let text = std::fs::read_to_string(entry.unwrap().path()).unwrap();
        ids.extend(text.lines().filter_map(|l| l.strip_prefix("id = \"")).map(|l| l.trim_end_matches('"').to_owned()));
    }
    ids.sort();
    ids
}

/// Whether a report's page marks something as the paper's item `id` (a `data-paper` attribute may list several).
fn paper_marked(html: &str, id: &str) -> bool {
    html.match_indices("data-paper=\"").any(|(at, m)| {
        let rest = &html[at + m.len()..];
        rest[..rest.find('"').unwrap()].split(' ').any(|x| x == id)
    })
}

#[test]
fn reproduce_says_its_cost_then_makes_every_paper_item_in_one_report_and_carries_on_when_run_again() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let specs = out.path().join("specs");
    std::fs::create_dir_all(&specs).unwrap();
    small_specs(&specs);
    let (specs_s, out_s, endpoint) = (specs.display().to_string(), out.path().display().to_string(), free_endpoint());
    let args = [
        "reproduce",
        "--specs",
        &specs_s,
        "--out",
        &out_s,
        "--run-id",
        "paper",
        "--trials",
        "1",
        "--steps",
        "2",
        "-k",
        "2",
        "--llm",
        "openai",
        "--base-url",
        llm.url(),
        "--listen",
        &endpoint,
        "--judge-llm",
        "openai",
        "--judge-base-url",
        llm.url(),
    ];
    let dir = out.path().join("paper");

    // Without --yes: the plan and its cost, measured on the server with two probe calls, and nothing run.
    let (stdout, stderr) = test_support::experiments::d2a_ok(&[&args[..], &["--probes", "2"]].concat());
    assert_eq!(stdout, "", "nothing started, nothing to print");
    for said in [
        "4 experiment(s)",
        "ablations: 6 line(s) x 1 setting(s): 6 run(s), 6 still to run",
        "the judge: about",
        "mean of 2 probe calls",
        "M prompt tokens",
        "add --yes to start",
    ] {
        assert!(stderr.contains(said), "{said:?} not said:\n{stderr}");
    }
    assert!(!dir.join("paper").exists(), "no experiment started without --yes");

    // With --yes: every experiment, the judges, and one report.
    let (stdout, _) = test_support::experiments::d2a_ok(&[&args[..], &["--yes"]].concat());
    let html_path = PathBuf::from(stdout.trim());
    assert_eq!(html_path, dir.join("report.html"));
    for judged in ["paper", "outdoor", "random-house"] {
        assert!(dir.join(judged).join("judge.json").is_file(), "{judged} judged");
    }
    assert!(!dir.join("ablations/judge.json").exists(), "the ablations name no heatmap: not judged");
    let html = std::fs::read_to_string(&html_path).unwrap();
    // Every item the specs name is drawn, under its number, except people's agreement, which needs people.
    let ids = paper_ids(&specs);
    assert!(ids.len() >= 17, "{ids:?}");
    for id in ids.iter().filter(|id| *id != "tab1") {
        assert!(paper_marked(&html, id), "paper item {id} not drawn");
    }
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(md.contains("| Figure 4 (a) | "), "the list of the paper's items:\n{md}");
    assert!(md.contains("not made: no human.json for paper"), "Table 1 said missing, and how to make it:\n{md}");
    assert!(md.contains("| Figure 1 | "), "the items of no run are listed too");
    // The settings of the four experiments stay apart, and the case studies are drawn as the paper does.
    assert!(html.contains("data-figure=\"dissatisfaction (outdoor/random-8)\""));
    assert!(html.contains("data-figure=\"heatmap (random-house/random-8)\""));
    assert!(html.contains("hunger (10 - value)"), "hunger drawn so that higher is better");

    // In a browser: every figure laid out.
    let page = dom_and_screenshot(&format!("file://{}", html_path.display()), "reproduce-report.png", "1000,9000");
    let figures = html.matches("<figure class=\"figure\"").count();
    assert_eq!(attr(&page, "id=\"figure-sizes\"", "data-count"), Some(figures.to_string()));
    let sizes = &page[page.find("id=\"figure-sizes\"").unwrap()..];
    let sizes = &sizes[sizes.find('>').unwrap() + 1..sizes.find("</pre>").unwrap()];
    for line in sizes.lines() {
        let (name, size) = line.rsplit_once('=').unwrap();
        let (w, h) = size.split_once('x').unwrap();
        assert!(w.parse::<u32>().unwrap() > 100 && h.parse::<u32>().unwrap() > 100, "figure {name} is {size}");
    }
    let kept = artefacts().join("reproduce");
    let _ = std::fs::remove_dir_all(&kept);
    copy_results(&dir, &kept);

    // People as judges (Table 1): a questionnaire of the paper's comparisons, answered as the judge answered
    // them, read back beside the judge's verdicts.
    let judged = dir.join("paper");
    let (judged_s, questions) = (judged.display().to_string(), out.path().join("questions"));
    let questions_s = questions.display().to_string();
    let judge = ["--judge-llm", "openai", "--judge-base-url", llm.url()];
    let export = ["judge", &judged_s, "-k", "2", "--export-human", &questions_s, "--human-pairs", "2"];
    test_support::experiments::d2a_ok(&[&export[..], &judge].concat());
    let template = std::fs::read_to_string(questions.join("answers-template.csv")).unwrap();
    let results: serde_json::Value =
        serde_json::from_slice(&std::fs::read(judged.join("judge.json")).unwrap()).unwrap();
    let answers = out.path().join("ann.csv");
    std::fs::write(&answers, test_support::questionnaire::answered_as_the_model(&template, &results, "ann")).unwrap();
    test_support::experiments::d2a_ok(&["judge", &judged_s, "--import-human", answers.to_str().unwrap()]);
    assert!(judged.join("human.json").is_file(), "people's agreement kept beside the judge's verdicts");

    // Run again: nothing is run twice, the judges and the categories answer from the cache, and the
    // report draws the same figures, and Table 1 now.
    let calls_before = llm.served();
    let (_, stderr) = test_support::experiments::d2a_ok(&[&args[..], &["--yes", "--probes", "0"]].concat());
    assert_eq!(stderr.matches(": already finished").count(), 16, "every trial kept:\n{stderr}");
    assert!(stderr.contains("6 run(s), 0 still to run"), "{stderr}");
    assert_eq!(llm.served(), calls_before, "no model call the second time");
    let again = std::fs::read_to_string(&html_path).unwrap();
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(!paper_marked(&html, "tab1") && paper_marked(&again, "tab1"), "Table 1 drawn from human.json:\n{md}");
    assert_eq!(again.matches("<figure class=\"figure\"").count(), figures);
    assert!(!md.contains("not made: no human.json"), "Table 1 made:\n{md}");
    assert!(
        md.contains("| ann | 2 | 100% | 100% | 100% | 100% |"),
        "the person agrees with the judge throughout:\n{md}"
    );
}
