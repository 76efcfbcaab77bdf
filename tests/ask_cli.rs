//! `qwengrasp ask` end to end, as a user runs it: the real binary, real HTTP to a local
//! server that replays a recorded model reply, the JSON object on stdout, and one clear
//! line on stderr when the server fails.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::mpsc;
use std::thread;

fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_qwengrasp"))
}

fn scene() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes/synth-table-three")
}

/// Serves one request with `status` and `body` (SSE when `sse`), handing the request's
/// head and body back through the channel.
fn serve_once(status: u16, body: String, sse: bool) -> (String, mpsc::Receiver<(String, String)>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = mpsc::channel();
    thread::spawn(move || {
        let (mut s, _) = listener.accept().unwrap();
        let mut r = BufReader::new(s.try_clone().unwrap());
        let mut head = String::new();
        let mut len = 0usize;
        loop {
            let mut line = String::new();
            r.read_line(&mut line).unwrap();
            if let Some(v) = line.to_ascii_lowercase().strip_prefix("content-length:") {
                len = v.trim().parse().unwrap();
            }
            head.push_str(&line);
            if line == "\r\n" {
                break;
            }
        }
        let mut req = vec![0u8; len];
        r.read_exact(&mut req).unwrap();
        tx.send((head, String::from_utf8_lossy(&req).into_owned()))
            .unwrap();
        let ctype = if sse {
            "text/event-stream"
        } else {
            "application/json"
        };
        let reason = if status == 200 { "OK" } else { "Error" };
        write!(
            s,
            "HTTP/1.1 {status} {reason}\r\nContent-Type: {ctype}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        )
        .unwrap();
        s.flush().unwrap();
    });
    (format!("http://{addr}/v1"), rx)
}

fn sse(text_pieces: &[&str]) -> String {
    let mut b = String::new();
    for p in text_pieces {
        let chunk = serde_json::json!({
            "object": "chat.completion.chunk",
            "model": "Qwen/Qwen2.5-VL-7B-Instruct",
            "choices": [{"index": 0, "delta": {"content": p}, "finish_reason": null}]
        });
        b += &format!("data: {chunk}\n\n");
    }
    let end = serde_json::json!({
        "object": "chat.completion.chunk",
        "choices": [{"index": 0, "delta": {}, "finish_reason": "stop"}]
    });
    b += &format!("data: {end}\n\ndata: [DONE]\n\n");
    b
}

fn no_retry_config() -> (tempfile::TempDir, PathBuf) {
    no_retry_config_with("")
}

/// [`no_retry_config`] with more `[vlm]` lines.
fn no_retry_config_with(vlm_lines: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("config.toml");
    std::fs::write(
        &p,
        format!("[vlm]\nretries = 0\ntimeout_s = 10.0\nfirst_byte_timeout_s = 5.0\n{vlm_lines}"),
    )
    .unwrap();
    (dir, p)
}

#[test]
fn grasp_over_openai_sse_maps_the_box_and_plans() {
    // Qwen2.5-VL answers in pixels of the 756x560 image sent for the 640x480 scene: the
    // red box [375, 202, 446, 294] is [443, 236, 527, 343] there.
    let reply = r#"{"kind":"grasp","target":"red box","bbox_2d":[443,236,527,343],"reply":"Grasping the red box."}"#;
    let (half_a, half_b) = reply.split_at(30);
    let (url, rx) = serve_once(200, sse(&[half_a, half_b]), true);
    let (_d, cfg) = no_retry_config();
    let out = Command::new(bin())
        .args(["ask"])
        .arg(scene())
        .args(["grasp the red box", "--json", "--endpoint", &url])
        .args(["--model", "Qwen/Qwen2.5-VL-7B-Instruct", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["kind"], "grasp");
    assert_eq!(v["target"], "red box");
    // 443*640/756 = 375.0, 236*480/560 = 202.3, 527*640/756 = 446.1, 343*480/560 = 294
    assert_eq!(v["box"], serde_json::json!([375, 202, 447, 294]));
    assert_eq!(v["backend"], "openai");
    assert_eq!(v["model"], "Qwen/Qwen2.5-VL-7B-Instruct");
    assert!(v["latency_ms"].as_f64().unwrap() > 0.0);
    assert!(v["plan"]["grasp"].is_object(), "{}", v["plan"]);
    for k in [
        "kind",
        "target",
        "box",
        "candidates",
        "reply",
        "backend",
        "model",
        "latency_ms",
        "plan",
    ] {
        assert!(v.get(k).is_some(), "missing {k}");
    }
    // The request: the scene image resized to 756x560 as a data URL, the system prompt
    // naming that frame in absolute pixels.
    let (head, body) = rx.recv().unwrap();
    assert!(head.starts_with("POST /v1/chat/completions "), "{head}");
    let req: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(req["stream"], true);
    let sys = req["messages"][0]["content"].as_str().unwrap();
    assert!(
        sys.contains("756x560") && sys.contains("absolute pixel"),
        "{sys}"
    );
    let last = req["messages"].as_array().unwrap().last().unwrap();
    let parts = last["content"].as_array().unwrap();
    assert!(
        parts.iter().any(|p| p["image_url"]["url"]
            .as_str()
            .is_some_and(|u| u.starts_with("data:image/jpeg;base64,"))),
        "{last}"
    );
    assert!(parts.iter().any(|p| p["text"] == "grasp the red box"));
}

#[test]
fn an_error_reply_is_one_line_naming_the_reason() {
    let body =
        r#"{"error":{"code":401,"message":"Invalid API Key","type":"authentication_error"}}"#;
    let (url, _rx) = serve_once(401, body.to_string(), false);
    let (_d, cfg) = no_retry_config();
    let out = Command::new(bin())
        .arg("ask")
        .arg(scene())
        .args([
            "grasp the red box",
            "--json",
            "--endpoint",
            &url,
            "--model",
            "qwen3-vl-8b-instruct",
            "--config",
        ])
        .arg(&cfg)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(out.stdout.is_empty());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        err.contains("401") && err.contains("Invalid API Key"),
        "{err}"
    );
}

#[test]
fn an_unreachable_server_is_one_line() {
    // A port that was just free: nothing listens there.
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let (_d, cfg) = no_retry_config();
    let out = Command::new(bin())
        .arg("ask")
        .arg(scene())
        .args([
            "grasp the red box",
            "--endpoint",
            &format!("http://127.0.0.1:{port}/v1"),
        ])
        .args(["--model", "qwen3-vl-8b-instruct", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("cannot reach"), "{err}");
}

#[test]
fn an_unknown_model_generation_is_refused_before_sending() {
    let out = Command::new(bin())
        .arg("ask")
        .arg(scene())
        .args([
            "grasp the red box",
            "--endpoint",
            "http://127.0.0.1:9/v1",
            "--model",
            "my-finetune",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("generation") && err.contains("my-finetune"),
        "{err}"
    );
}

#[test]
fn offline_ask_grounds_plans_and_says_offline() {
    let out = Command::new(bin())
        .arg("ask")
        .arg(scene())
        .args(["please grasp the red box", "--json", "--offline"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["kind"], "grasp");
    assert_eq!(v["target"], "red box");
    assert_eq!(v["box"], serde_json::json!([375, 202, 446, 294]));
    assert_eq!(v["backend"], "offline");
    assert!(v["reply"].as_str().unwrap().contains("offline"));
    assert!(v["plan"]["grasp"].is_object());

    let out = Command::new(bin())
        .arg("ask")
        .arg(scene())
        .args(["who are you?", "--json", "--offline"])
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["kind"], "irrelevant");
    assert!(v["box"].is_null() && v["plan"].is_null());
}

/// `ask --json` on a frame without labels (a graspsim render, objects stripped) lists
/// the marks it saw, each with box, colour, size, height and shape; the harness's mask
/// says where the objects really are, and each random object's colour word is its
/// mark's. A mark's number then grasps that mark, and plans on it.
#[test]
fn ask_json_on_an_unlabelled_frame_lists_the_marks() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/unlabelled");
    let run = |what: &str| -> serde_json::Value {
        let out = Command::new(bin())
            .arg("ask")
            .arg(root.join("scene_001"))
            .args([what, "--json", "--offline"])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let v = run("which ones can you see?");
    let marks = v["marks"].as_array().expect("marks listed");
    assert_eq!(marks.len(), 6, "{marks:?}");
    let mask = image::open(root.join("truth/scene_001/mask.png"))
        .unwrap()
        .to_luma8();
    let state: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(root.join("truth/scene_001/state.json")).unwrap(),
    )
    .unwrap();
    for o in state["objects"].as_array().unwrap() {
        let id = o["id"].as_u64().unwrap() as u8;
        let (mut x1, mut y1, mut x2, mut y2) = (u32::MAX, u32::MAX, 0, 0);
        for (u, v, p) in mask.enumerate_pixels() {
            if p.0[0] == id {
                (x1, y1, x2, y2) = (x1.min(u), y1.min(v), x2.max(u + 1), y2.max(v + 1));
            }
        }
        let truth = qwengrasp::scene::PixelBox { x1, y1, x2, y2 };
        let b = |m: &serde_json::Value| {
            let a: Vec<u32> = m["box"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_u64().unwrap() as u32)
                .collect();
            qwengrasp::scene::PixelBox {
                x1: a[0],
                y1: a[1],
                x2: a[2],
                y2: a[3],
            }
        };
        let m = marks
            .iter()
            .find(|m| b(m).iou(&truth) >= 0.5)
            .unwrap_or_else(|| panic!("no mark on the {}", o["label"]));
        assert!(m["size_m"][0].as_f64().unwrap() > 0.01, "{m}");
        assert!(m["height_m"].as_f64().unwrap() > 0.01, "{m}");
        assert!(m["shape"].is_string(), "{m}");
        let label = o["label"].as_str().unwrap();
        if o["source"] == "random" {
            assert_eq!(
                Some(m["colour"].as_str().unwrap()),
                label.split(' ').next(),
                "{m}"
            );
        }
    }
    let v = run("grab number 3");
    assert_eq!(v["kind"], "grasp", "{v}");
    assert_eq!(v["box"], marks[2]["box"]);
    assert!(v["plan"]["grasp"].is_object(), "{v}");
}

/// `[vlm] grounding = "marks"` over real HTTP: the image sent carries the numbered
/// marks (yellow labels on the objects), the system prompt asks for a mark, and the
/// verdict's box is the named mark's box, for each Qwen generation's answer style. Bad
/// answers (a mark not on the image, two marks, a box instead, a cut-off reply) never
/// grasp, and say why.
#[test]
fn marks_grounding_reads_each_generations_answer_and_refuses_bad_ones() {
    let frame = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/unlabelled/scene_001");
    let (_dir, cfg) = no_retry_config_with("grounding = \"marks\"\n");
    let ask = |model: &str, reply: &str| -> (serde_json::Value, serde_json::Value) {
        let (url, rx) = serve_once(200, sse(&[reply]), true);
        let out = Command::new(bin())
            .arg("ask")
            .arg(&frame)
            .args(["grab the purple thing", "--json", "--endpoint", &url])
            .args(["--model", model, "--config"])
            .arg(&cfg)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let (_, body) = rx.recv().unwrap();
        (
            serde_json::from_slice(&out.stdout).unwrap(),
            serde_json::from_str(&body).unwrap(),
        )
    };
    // Each generation's way of answering with mark 3.
    for (model, reply) in [
        ("Qwen/Qwen-VL-Chat", "The purple object is mark 3."),
        (
            "Qwen/Qwen2-VL-7B-Instruct",
            r#"{"kind": "grasp", "target": "purple object", "mark": "3", "reply": "Grasping mark 3."}"#,
        ),
        (
            "Qwen/Qwen2.5-VL-7B-Instruct",
            "```json\n{\"kind\": \"grasp\", \"target\": \"purple object\", \"mark\": 3, \"reply\": \"Grasping the purple object.\"}\n```",
        ),
        (
            "Qwen/Qwen3-VL-8B-Instruct",
            "<think>The purple one carries the label 3.</think>\n{\"kind\": \"grasp\", \"target\": \"purple object\", \"mark\": [3], \"reply\": \"Grasping it.\"}",
        ),
    ] {
        let (v, req) = ask(model, reply);
        let marks = v["marks"].as_array().expect("marks listed");
        assert_eq!(v["kind"], "grasp", "{model}: {v}");
        assert_eq!(v["box"], marks[2]["box"], "{model}: {v}");
        assert!(v["plan"]["grasp"].is_object(), "{model}: {v}");
        let sys = req["messages"][0]["content"].as_str().unwrap();
        assert!(
            sys.contains("numbered marks") && sys.contains("6 marks, numbered 1 to 6"),
            "{sys}"
        );
        // No few-shot turns answering with boxes: the system prompt, then the question.
        assert_eq!(req["messages"].as_array().unwrap().len(), 2, "{req}");
    }
    // The image sent carries the labels: yellow pixels the frame itself lacks.
    let (_, req) = ask(
        "Qwen/Qwen2.5-VL-7B-Instruct",
        r#"{"kind":"grasp","mark":3}"#,
    );
    let url = req["messages"][1]["content"]
        .as_array()
        .unwrap()
        .iter()
        .find_map(|p| p["image_url"]["url"].as_str())
        .unwrap()
        .to_string();
    use base64::Engine as _;
    let jpeg = base64::engine::general_purpose::STANDARD
        .decode(url.split(',').nth(1).unwrap())
        .unwrap();
    let sent = image::load_from_memory(&jpeg).unwrap().to_rgb8();
    let yellow = |img: &image::RgbImage| {
        img.pixels()
            .filter(|p| p.0[0] > 220 && p.0[1] > 180 && p.0[1] < 240 && p.0[2] < 60)
            .count()
    };
    let original = image::open(frame.join("color.png")).unwrap().to_rgb8();
    assert!(
        yellow(&sent) > yellow(&original) + 200,
        "no mark labels on the image sent ({} vs {} yellow pixels)",
        yellow(&sent),
        yellow(&original)
    );
    // Bad answers: no grasp, the reason said.
    for (reply, kind, says) in [
        (
            r#"{"kind":"grasp","mark":9}"#,
            "erroneous",
            "mark 9, which is not on the image (marks 1 to 6)",
        ),
        (
            r#"{"kind":"grasp","mark":[3,6]}"#,
            "clarify",
            "mark 3 or mark 6",
        ),
        (
            r#"{"kind":"grasp","bbox_2d":[450,10,500,120]}"#,
            "erroneous",
            "gave a box, not a mark number",
        ),
        (
            r#"{"kind":"grasp","mark":"three"}"#,
            "erroneous",
            "mark is unusable",
        ),
        (r#"{"kind":"grasp","mark":3"#, "erroneous", "cut off"),
    ] {
        let (v, _) = ask("Qwen/Qwen2.5-VL-7B-Instruct", reply);
        assert_eq!(v["kind"], kind, "{reply}: {v}");
        assert!(v["plan"].is_null(), "{reply}: {v}");
        assert!(v["reply"].as_str().unwrap().contains(says), "{reply}: {v}");
    }
}
