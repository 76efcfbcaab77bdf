//! Every raw output of `../shared/vlm/replay-outputs.md` (R1-R12, V1-V12), copied here
//! verbatim, mapped to its verdict and box in pixels of the ORIGINAL image. The expected
//! boxes were worked out by hand from each generation's frame (Qwen-VL: v/999*W;
//! Qwen2-VL and Qwen3-VL: v/1000*W; Qwen2.5-VL: v*W/W_sent), rounded outward (x1, y1
//! down; x2, y2 up) and clamped to the image.

use proptest::prelude::*;
use qwengrasp::scene::PixelBox;
use qwengrasp::vlm::FinishReason;
use qwengrasp::vlm::Generation::{self, *};
use qwengrasp::vlm::parse::parse_reply;
use qwengrasp::vlm::verdict::{FrameContext, VerdictKind, decide};

use VerdictKind::{Clarify, Erroneous, Grasp, Irrelevant};

struct Case {
    id: &'static str,
    raw: &'static str,
    generation: Generation,
    /// (original w, h), (sent w, h)
    original: (u32, u32),
    sent: (u32, u32),
    finish: FinishReason,
    kind: VerdictKind,
    target: Option<&'static str>,
    /// The grasp box, or for clarify the candidates, original pixels.
    boxes: &'static [[u32; 4]],
}

const VGA: (u32, u32) = (640, 480);
const VGA_SENT: (u32, u32) = (756, 560);

fn cases() -> Vec<Case> {
    use FinishReason::{Length, Stop};
    vec![
        Case {
            id: "R1",
            raw: "<ref>击掌</ref><box>(536,509),(588,602)</box>",
            generation: QwenVl,
            original: VGA,
            sent: VGA,
            finish: Stop,
            kind: Grasp,
            target: Some("击掌"),
            // 536*640/999 = 343.4, 509*480/999 = 244.6, 588*640/999 = 376.7, 602*480/999 = 289.2
            boxes: &[[343, 244, 377, 290]],
        },
        Case {
            id: "R2",
            raw: "<ref>上海环球金融中心</ref><box>(667,437),(760,874)</box>和<ref>东方明珠</ref><box>(506,75),(582,946)</box>",
            generation: QwenVl,
            original: VGA,
            sent: VGA,
            finish: Stop,
            kind: Clarify,
            target: Some("上海环球金融中心"),
            // 427.3, 209.9, 486.9, 419.9 | 324.2, 36.0, 372.9, 454.5
            boxes: &[[427, 209, 487, 420], [324, 36, 373, 455]],
        },
        Case {
            id: "R3",
            raw: "<ref> Woman</ref><box>(451,379),(731,806)</box> and<ref> her dog</ref><box>(219,424),(576,896)</box> playing on the beach",
            generation: QwenVl,
            original: VGA,
            sent: VGA,
            finish: Stop,
            kind: Clarify,
            target: Some("Woman"),
            // 288.9, 182.1, 468.3, 387.3 | 140.3, 203.7, 369.0, 430.5
            boxes: &[[288, 182, 469, 388], [140, 203, 370, 431]],
        },
        Case {
            id: "R4",
            raw: "<|object_ref_start|>击掌<|object_ref_end|><|box_start|>(531,516),(581,596)<|box_end|>",
            generation: Qwen2Vl,
            original: VGA,
            sent: VGA_SENT,
            finish: Stop,
            kind: Grasp,
            target: Some("击掌"),
            // 339.84, 247.68, 371.84, 286.08
            boxes: &[[339, 247, 372, 287]],
        },
        Case {
            id: "R5",
            raw: "图片(460,66),(683,252)",
            generation: Qwen2Vl,
            original: VGA,
            sent: VGA_SENT,
            finish: Stop,
            kind: Grasp,
            target: Some("图片"),
            // 294.4, 31.68, 437.12, 120.96
            boxes: &[[294, 31, 438, 121]],
        },
        Case {
            id: "R6",
            raw: "```json\n[\n\t{\"bbox_2d\": [765, 394, 891, 550], \"label\": \"top right brown cake\"}\n]\n```",
            generation: Qwen25Vl,
            // Absolute pixels of a 1024x1024 input; the original was twice that.
            original: (2048, 2048),
            sent: (1024, 1024),
            finish: Stop,
            kind: Grasp,
            target: Some("top right brown cake"),
            boxes: &[[1530, 788, 1782, 1100]],
        },
        Case {
            id: "R7",
            raw: "```json\n[\n\t{\"bbox_2d\": [1098, 1304, 1576, 1900], \"label\": \"shadow of the paper fox\"}\n]\n```",
            generation: Qwen25Vl,
            original: (1960, 2240),
            sent: (1960, 2240),
            finish: Stop,
            kind: Grasp,
            target: Some("shadow of the paper fox"),
            boxes: &[[1098, 1304, 1576, 1900]],
        },
        Case {
            id: "R8",
            raw: "```json\n[\n    {\"bbox_2d\": [25, 6, 87, 124], \"label\": \"ice cream\"},\n    {\"bbox_2d\": [149, 196, 308, 283], \"label\": \"sunglasses\"}\n]\n```\n\nThere are 12 items in the image.",
            generation: Qwen25Vl,
            original: VGA,
            sent: VGA_SENT,
            finish: Stop,
            kind: Clarify,
            target: Some("ice cream"),
            // x*640/756, y*480/560: 21.2, 5.1, 73.7, 106.3 | 126.1, 168 (exact), 260.7, 242.6
            boxes: &[[21, 5, 74, 107], [126, 168, 261, 243]],
        },
        Case {
            id: "R9",
            raw: "43,378,996,957 cakes",
            generation: Qwen25Vl,
            original: (1008, 1008),
            sent: (1008, 1008),
            finish: Stop,
            kind: Grasp,
            target: Some("cakes"),
            boxes: &[[43, 378, 996, 957]],
        },
        Case {
            id: "R10",
            raw: "[\n  {\n    \"bbox\": [60, 395, 204, 578],\n    \"description\": \"巧克力蛋糕，顶部覆盖红色糖霜和彩色糖粒\"\n  }\n]",
            generation: Qwen25Vl,
            original: (812, 812),
            sent: (812, 812),
            finish: Stop,
            kind: Grasp,
            target: Some("巧克力蛋糕，顶部覆盖红色糖霜和彩色糖粒"),
            boxes: &[[60, 395, 204, 578]],
        },
        Case {
            id: "R11",
            raw: "```json\n[\n\t{\"point_2d\": [925, 618], \"label\": \"point_1\"}\n]\n```",
            generation: Qwen3Vl,
            original: VGA,
            sent: VGA_SENT,
            finish: Stop,
            // A point is not a box: no grasp, say why.
            kind: Erroneous,
            target: Some("point_1"),
            boxes: &[],
        },
        Case {
            id: "R12",
            raw: "json\n[\n    {\"bbox_2d\": [323, 118, 444, 825], \"label\": \"watch\"},\n    {\"bbox_2d\": [444, 118, 565, 825], \"label\": \"watch\"}\n]",
            generation: Qwen3Vl,
            original: VGA,
            sent: VGA_SENT,
            finish: Stop,
            kind: Clarify,
            target: Some("watch"),
            // 206.72, 56.64, 284.16, 396 (exact) | 284.16, 56.64, 361.6, 396
            boxes: &[[206, 56, 285, 396], [284, 56, 362, 396]],
        },
        Case {
            id: "V1",
            raw: r#"{"kind":"grasp","target":"red cup","bbox_2d":[412,288,530,471],"reply":"Found the red cup on the left; grasping it."}"#,
            generation: Qwen3Vl,
            original: VGA,
            sent: VGA_SENT,
            finish: Stop,
            kind: Grasp,
            target: Some("red cup"),
            // 263.68, 138.24, 339.2, 226.08
            boxes: &[[263, 138, 340, 227]],
        },
        Case {
            id: "V2",
            raw: r#"{"kind":"erroneous","target":"banana","bbox_2d":null,"reply":"I can't see a banana on the table. Please check the scene or the instruction."}"#,
            generation: Qwen3Vl,
            original: VGA,
            sent: VGA_SENT,
            finish: Stop,
            kind: Erroneous,
            target: Some("banana"),
            boxes: &[],
        },
        Case {
            id: "V3",
            raw: r#"{"kind":"irrelevant","target":null,"bbox_2d":null,"reply":"I am a grasping assistant; tell me which object on the table to pick up."}"#,
            generation: Qwen3Vl,
            original: VGA,
            sent: VGA_SENT,
            finish: Stop,
            kind: Irrelevant,
            target: None,
            boxes: &[],
        },
        Case {
            id: "V4",
            raw: "Sure! Here is the result:\n```json\n{\"kind\":\"grasp\",\"target\":\"blue box\",\"bbox_2d\":[101,220,188,330],\"reply\":\"Grasping the blue box.\"}\n```",
            generation: Qwen3Vl,
            original: VGA,
            sent: VGA_SENT,
            finish: Stop,
            kind: Grasp,
            target: Some("blue box"),
            // 64.64, 105.6, 120.32, 158.4
            boxes: &[[64, 105, 121, 159]],
        },
        Case {
            id: "V5",
            raw: "收到！已经锁定那个红彤彤的苹果啦，准备抓取。\n{\n\"name\": \"红色的苹果\",\n\"bbox\": [484, 241, 540, 308]\n}",
            generation: Qwen25Vl,
            original: VGA,
            sent: VGA_SENT,
            finish: Stop,
            kind: Grasp,
            target: Some("红色的苹果"),
            // 409.7, 206.6, 457.1, 264 (exact)
            boxes: &[[409, 206, 458, 264]],
        },
        Case {
            id: "V6",
            raw: "{'kind': 'grasp', 'target': 'cup', 'bbox_2d': [10, 20, 110, 140], 'reply': 'OK', 'ok': True}",
            generation: Qwen3Vl,
            original: VGA,
            sent: VGA_SENT,
            finish: Stop,
            kind: Grasp,
            target: Some("cup"),
            // 6.4, 9.6, 70.4, 67.2
            boxes: &[[6, 9, 71, 68]],
        },
        Case {
            id: "V7",
            raw: r#"{"kind":"grasp","target":"trowel head","bbox_2d":[19,300,154,476],"reply":"..."}"#,
            generation: Qwen25Vl,
            // Sent 364x448; y2 = 476 spills below it: clamp. Original twice the size.
            original: (728, 896),
            sent: (364, 448),
            finish: Stop,
            kind: Grasp,
            target: Some("trowel head"),
            boxes: &[[38, 600, 308, 896]],
        },
        Case {
            id: "V8",
            raw: r#"{"kind":"grasp","target":"cup","bbox_2d":[[50,60,120,150],[300,80,380,170]],"reply":"There are two cups."}"#,
            generation: Qwen3Vl,
            original: VGA,
            sent: VGA_SENT,
            finish: Stop,
            kind: Clarify,
            target: Some("cup"),
            // 32, 28.8, 76.8, 72 | 192, 38.4, 243.2, 81.6
            boxes: &[[32, 28, 77, 72], [192, 38, 244, 82]],
        },
        Case {
            id: "V9",
            raw: "```json\n[{\"bbox_2d\": [412, 288, 530, 471], \"label\": \"red cup\"}]\n```",
            generation: Qwen3Vl,
            original: VGA,
            sent: VGA_SENT,
            finish: Stop,
            kind: Grasp,
            target: Some("red cup"),
            boxes: &[[263, 138, 340, 227]],
        },
        Case {
            id: "V10",
            raw: r#"{"kind":"grasp","target":"sponge","bbox_2d":[233,41"#,
            generation: Qwen3Vl,
            original: VGA,
            sent: VGA_SENT,
            finish: Length,
            kind: Erroneous,
            target: Some("sponge"),
            boxes: &[],
        },
        Case {
            id: "V11",
            raw: r#"{"kind":"erroneous","target":"scissors","bbox_2d":[0,0,0,0],"reply":"No scissors visible."}"#,
            generation: Qwen3Vl,
            original: VGA,
            sent: VGA_SENT,
            finish: Stop,
            kind: Erroneous,
            target: Some("scissors"),
            boxes: &[],
        },
        Case {
            id: "V12",
            raw: "<think>The user wants the mug...</think>\n{\"kind\":\"grasp\",\"target\":\"mug\",\"bbox_2d\":[600,310,720,455],\"reply\":\"Grasping the mug.\"}",
            generation: Qwen3Vl,
            original: VGA,
            sent: VGA_SENT,
            finish: Stop,
            kind: Grasp,
            target: Some("mug"),
            // 384, 148.8, 460.8, 218.4
            boxes: &[[384, 148, 461, 219]],
        },
    ]
}

fn ctx(c: &Case) -> FrameContext {
    FrameContext {
        generation: c.generation,
        sent_w_px: c.sent.0,
        sent_h_px: c.sent.1,
        original_w_px: c.original.0,
        original_h_px: c.original.1,
    }
}

fn px(b: &[u32; 4]) -> PixelBox {
    PixelBox {
        x1: b[0],
        y1: b[1],
        x2: b[2],
        y2: b[3],
    }
}

#[test]
fn every_replay_output_gives_its_verdict_and_box() {
    let mut failures = Vec::new();
    for c in cases() {
        let v = decide(&parse_reply(c.raw), &c.finish, &ctx(&c));
        let want_boxes: Vec<PixelBox> = c.boxes.iter().map(px).collect();
        let (got_box, got_cands) = (v.box_px(), v.candidates().to_vec());
        let ok = v.kind() == c.kind
            && v.target() == c.target
            && match c.kind {
                Grasp => got_box == Some(want_boxes[0]) && want_boxes.len() == 1,
                Clarify => got_box.is_none() && got_cands == want_boxes,
                _ => got_box.is_none(),
            };
        if !ok {
            failures.push(format!("{}: got {:?}", c.id, v));
        }
        // Never a grasp without a box, never a box on anything but a grasp.
        assert_eq!(v.kind() == Grasp, v.box_px().is_some(), "{}", c.id);
        assert!(!v.reply.is_empty(), "{}: empty reply", c.id);
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn erroneous_and_cut_off_replies_say_why() {
    let c = &cases()[21]; // V10
    assert_eq!(c.id, "V10");
    let v = decide(&parse_reply(c.raw), &c.finish, &ctx(c));
    assert!(v.reply.contains("cut off"), "{}", v.reply);
    let c = &cases()[10]; // R11
    let v = decide(&parse_reply(c.raw), &c.finish, &ctx(c));
    assert!(v.reply.contains("point"), "{}", v.reply);
    let c = &cases()[22]; // V11
    let v = decide(&parse_reply(c.raw), &c.finish, &ctx(c));
    assert_eq!(v.reply, "No scissors visible.");
    assert!(v.note.unwrap().contains("dropped"));
}

#[test]
fn a_box_read_in_the_wrong_generation_lands_elsewhere() {
    // The same JSON box means different pixels for Qwen2.5-VL and Qwen3-VL: the
    // generation matters, so it can never be guessed silently.
    let raw = r#"{"kind":"grasp","target":"cup","bbox_2d":[300,200,400,300],"reply":"ok"}"#;
    let mut c = FrameContext {
        generation: Qwen25Vl,
        sent_w_px: 756,
        sent_h_px: 560,
        original_w_px: 640,
        original_h_px: 480,
    };
    let a = decide(&parse_reply(raw), &FinishReason::Stop, &c)
        .box_px()
        .unwrap();
    c.generation = Qwen3Vl;
    let b = decide(&parse_reply(raw), &FinishReason::Stop, &c)
        .box_px()
        .unwrap();
    assert_eq!(a, px(&[253, 171, 339, 258]));
    assert_eq!(b, px(&[192, 96, 256, 144]));
}

#[test]
fn boxes_wholly_outside_or_inverted_are_handled() {
    let c = FrameContext {
        generation: Qwen3Vl,
        sent_w_px: 756,
        sent_h_px: 560,
        original_w_px: 640,
        original_h_px: 480,
    };
    // Corners given in the wrong order: ordered.
    let v = decide(
        &parse_reply(r#"{"kind":"grasp","target":"a","bbox_2d":[500,500,100,100]}"#),
        &FinishReason::Stop,
        &c,
    );
    assert_eq!(v.box_px(), Some(px(&[64, 48, 320, 240])));
    // Wholly outside the image: not a grasp.
    let v = decide(
        &parse_reply(r#"{"kind":"grasp","target":"a","bbox_2d":[1100,1200,1300,1400]}"#),
        &FinishReason::Stop,
        &c,
    );
    assert_eq!(v.kind(), Erroneous);
    assert!(v.reply.contains("outside"), "{}", v.reply);
    // A prose-only answer never moves anything.
    let v = decide(
        &parse_reply("Hello! I can pick things up."),
        &FinishReason::Stop,
        &c,
    );
    assert_eq!(v.kind(), Irrelevant);
    assert_eq!(v.reply, "Hello! I can pick things up.");
}

/// Raw outputs to mutate: the replay texts.
fn seeds() -> Vec<&'static str> {
    cases().into_iter().map(|c| c.raw).collect()
}

fn arb_generation() -> impl Strategy<Value = Generation> {
    prop_oneof![Just(QwenVl), Just(Qwen2Vl), Just(Qwen25Vl), Just(Qwen3Vl)]
}

/// A random edit of a seed: cut, splice in noise, duplicate a slice, swap digits.
fn mutated() -> impl Strategy<Value = String> {
    let n = seeds().len();
    (
        0..n,
        prop::collection::vec(
            (0usize..400, 0u8..5, "[\\[\\]{}(),:\"'0-9a-z<>|/ \\n-]{0,6}"),
            0..6,
        ),
    )
        .prop_map(|(k, edits)| {
            let mut s: Vec<char> = seeds()[k].chars().collect();
            for (pos, op, noise) in edits {
                let at = if s.is_empty() { 0 } else { pos % (s.len() + 1) };
                match op {
                    0 => s.truncate(at),
                    1 => {
                        let tail = s.split_off(at);
                        s.extend(noise.chars());
                        s.extend(tail);
                    }
                    2 => {
                        let end = (at + noise.len() + 3).min(s.len());
                        let dup: Vec<char> = s[at..end].to_vec();
                        s.splice(at..at, dup);
                    }
                    3 => {
                        for c in s.iter_mut().skip(at).take(8) {
                            if c.is_ascii_digit() {
                                *c = noise.chars().find(|d| d.is_ascii_digit()).unwrap_or('9');
                            }
                        }
                    }
                    _ => {
                        if at < s.len() {
                            s.remove(at);
                        }
                    }
                }
            }
            s.into_iter().collect()
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 5_000, ..ProptestConfig::default() })]

    /// 5,000 mutated replay outputs (and 5,000 random texts below): never a panic,
    /// never a grasp whose box leaves the original image or has no area.
    #[test]
    fn mutated_outputs_never_panic_nor_box_outside(
        raw in mutated(),
        generation in arb_generation(),
        ow in 1u32..2000, oh in 1u32..2000, sw in 1u32..2000, sh in 1u32..2000,
        cut in any::<bool>(),
    ) {
        check(&raw, generation, ow, oh, sw, sh, cut)?;
    }

    #[test]
    fn random_outputs_never_panic_nor_box_outside(
        raw in "(\\PC|[{}\\[\\]():,\"'<>|0-9])*",
        generation in arb_generation(),
        ow in 1u32..2000, oh in 1u32..2000, sw in 1u32..2000, sh in 1u32..2000,
        cut in any::<bool>(),
    ) {
        check(&raw, generation, ow, oh, sw, sh, cut)?;
    }
}

fn check(
    raw: &str,
    generation: Generation,
    ow: u32,
    oh: u32,
    sw: u32,
    sh: u32,
    cut: bool,
) -> Result<(), TestCaseError> {
    let c = FrameContext {
        generation,
        sent_w_px: sw,
        sent_h_px: sh,
        original_w_px: ow,
        original_h_px: oh,
    };
    let finish = if cut {
        FinishReason::Length
    } else {
        FinishReason::Stop
    };
    let v = decide(&parse_reply(raw), &finish, &c);
    prop_assert_eq!(v.kind() == Grasp, v.box_px().is_some());
    for b in v.box_px().iter().chain(v.candidates()) {
        prop_assert!(b.x1 < b.x2 && b.y1 < b.y2, "{:?}", b);
        prop_assert!(b.x2 <= ow && b.y2 <= oh, "{:?} outside {}x{}", b, ow, oh);
    }
    Ok(())
}

#[test]
fn a_cut_off_reply_never_grasps_even_with_four_numbers() {
    let c = FrameContext {
        generation: Qwen3Vl,
        sent_w_px: 756,
        sent_h_px: 560,
        original_w_px: 640,
        original_h_px: 480,
    };
    // "471" lost its last digits: the closed JSON has four numbers, but not the box.
    for raw in [
        r#"{"kind":"grasp","target":"cup","bbox_2d":[412,288,530,4"#,
        "43,378,996,95",
    ] {
        let v = decide(&parse_reply(raw), &FinishReason::Length, &c);
        assert_eq!(v.kind(), Erroneous, "{raw}: {v:?}");
        assert!(v.box_px().is_none());
    }
}
