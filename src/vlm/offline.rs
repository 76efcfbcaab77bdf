//! The offline grounder: a keyword baseline used when no model server is configured.
//!
//! It resolves an instruction against the scene's *labelled* objects only (labels,
//! attributes, boxes, and 3D positions from depth), with small tables of synonyms,
//! category words ("fruit", "tool") and function words ("light" -> flashlight). It is
//! the kind of baseline the QwenGrasp paper argues against; its value is that the app
//! works without a model server. Every reply starts with `[offline] `.
//!
//! How an instruction is read:
//! 1. Not a request (no grasp verb, and a greeting, thanks, a question, "who are
//!    you"...) -> `irrelevant`.
//! 2. The target phrase after the grasp verb gives a head noun ("the small black
//!    *thing*", "my *pills*") and modifiers; colours and materials filter hard;
//!    "with ..." words and purpose clauses ("something *to drink from*") score.
//! 3. Spatial words pick among what is left: left/right/top/bottom/corners/middle from
//!    box centres, front/back/nearest/farthest from depth, "left of X", "between X
//!    and Y", superlatives from physical sizes (box size x depth / focal length;
//!    heights above the RANSAC support plane).
//! 4. One object -> `grasp`; several equally good -> `clarify`; none -> `erroneous`.
//! 5. Follow-ups read the previous verdict: after a clarify, its candidates are the
//!    pool ("the left one", "the red one", "the second one"); "the other one" after a
//!    grasp takes another object of the same kind; "it" is the previous target.

use std::collections::HashSet;
use std::sync::OnceLock;

use nalgebra::Point3;

use crate::cloud::fit_support_plane;
use crate::scene::{PixelBox, Scene};
use crate::vlm::{Verdict, VerdictKind};

/// The keyword grounder. Stateless apart from what it says about itself.
#[derive(Debug, Clone)]
pub struct OfflineGrounder {
    self_description: String,
}

/// Where a labelled object is, from its box and the depth image.
#[derive(Debug, Clone, PartialEq)]
pub struct LocatedObject {
    /// Index into `scene.meta.objects`.
    pub index: usize,
    pub label: String,
    pub bbox: PixelBox,
    /// Box centre, pixels.
    pub centre_px: (f64, f64),
    /// Median optical-axis depth over the central half of the box, metres.
    pub depth_m: Option<f64>,
    /// Deprojected box centre in `frame`, metres.
    pub position_m: Option<Point3<f64>>,
    /// "base" when the scene knows `camera_to_base`, else "camera".
    pub frame: &'static str,
    /// Distance from the camera, metres (`f64::INFINITY` without depth).
    pub distance_m: f64,
    /// Physical box width and height (box pixels x depth / focal length), metres.
    pub size_m: Option<(f64, f64)>,
    /// Height of the object's top above the support plane, metres, when a plane fits.
    pub height_m: Option<f64>,
}

impl OfflineGrounder {
    pub fn new(self_description: impl Into<String>) -> Self {
        OfflineGrounder {
            self_description: self_description.into(),
        }
    }

    /// Positions and sizes of every labelled object (heights above the support plane
    /// included).
    pub fn locate(&self, scene: &Scene) -> Vec<LocatedObject> {
        locate_objects(scene, true)
    }

    /// `previous`: the verdict of the previous turn in this scene, for follow-ups like
    /// "no, the other one" / "the one left of it" / "the red one" after a clarify.
    pub fn ground(&self, scene: &Scene, instruction: &str, previous: Option<&Verdict>) -> Verdict {
        let toks = tokenize(instruction);
        let parsed = parse(&toks);
        if let Some(kind) = irrelevant_kind(&toks, &parsed, scene) {
            return self.irrelevant(kind, scene);
        }
        let needs_height = parsed
            .superlatives
            .iter()
            .chain(parsed.size_hints.iter())
            .any(|s| matches!(s, Sup::Tallest | Sup::Shortest));
        let located = locate_objects(scene, needs_height);
        let ctx = Ctx {
            scene,
            located: &located,
            vocab: scene.meta.objects.iter().map(ObjVocab::new).collect(),
        };
        ctx.resolve(&parsed, previous)
    }

    fn irrelevant(&self, kind: Smalltalk, scene: &Scene) -> Verdict {
        let labels: Vec<String> = scene.meta.objects.iter().map(|o| o.label.clone()).collect();
        let reply = match kind {
            Smalltalk::Identity => {
                let d = self.self_description.trim();
                d.strip_prefix("[offline] ").unwrap_or(d).to_string()
            }
            Smalltalk::Greeting => match labels.first() {
                Some(l) => format!("Hello! Tell me what to grasp, for example \"grasp the {l}\"."),
                None => "Hello! Tell me what to grasp.".into(),
            },
            Smalltalk::Thanks => "You're welcome.".into(),
            Smalltalk::Other => {
                if labels.is_empty() {
                    "That is not a grasp request, so I will not move.".into()
                } else {
                    format!(
                        "That is not a grasp request, so I will not move. I can grasp {}.",
                        join_or(
                            &labels
                                .iter()
                                .map(|l| format!("the {l}"))
                                .collect::<Vec<_>>()
                        )
                    )
                }
            }
        };
        Verdict {
            kind: VerdictKind::Irrelevant,
            target: None,
            box_px: None,
            candidates: Vec::new(),
            reply: format!("[offline] {reply}"),
            note: Some("offline keyword grounder: not a grasp request".into()),
        }
    }
}

// ---------------------------------------------------------------------------------
// Lexicon

const STOP: &[&str] = &[
    "the",
    "a",
    "an",
    "me",
    "my",
    "mine",
    "your",
    "you",
    "please",
    "pls",
    "could",
    "would",
    "will",
    "shall",
    "should",
    "i",
    "im",
    "id",
    "ive",
    "we",
    "us",
    "our",
    "this",
    "these",
    "those",
    "some",
    "any",
    "up",
    "to",
    "for",
    "of",
    "on",
    "in",
    "at",
    "with",
    "from",
    "into",
    "onto",
    "and",
    "or",
    "is",
    "are",
    "be",
    "was",
    "just",
    "now",
    "then",
    "also",
    "again",
    "kindly",
    "let",
    "lets",
    "go",
    "ahead",
    "robot",
    "there",
    "here",
    "very",
    "far",
    "side",
    "corner",
    "edge",
    "end",
    "make",
    "do",
    "use",
    "used",
    "have",
    "has",
    "had",
    "so",
    "might",
    "maybe",
    "no",
    "not",
    "nope",
    "yes",
    "instead",
    "actually",
    "hmm",
    "oh",
    "well",
    "okay",
    "ok",
    "sure",
    "one",
    "ones",
    "made",
    "out",
    "off",
    "over",
    "by",
    "as",
    "its",
    "it",
    "that",
    "which",
    "who",
    "what",
    "myself",
    "yourself",
    "something",
    "anything",
    "whatever",
    "need",
    "want",
    "like",
    "gimme",
    "give",
    "via",
    "put",
    "am",
    "where",
    "whats",
    "thats",
    "try",
    "rather",
    "really",
    "quickly",
    "carefully",
    "gently",
    "own",
    "possible",
    "if",
];

const GRASP_VERBS: &[&str] = &[
    "grasp", "grab", "pick", "pickup", "take", "get", "give", "gimme", "hand", "bring", "fetch",
    "pass", "lift", "collect", "retrieve", "remove", "move", "choose", "select", "seize", "snatch",
    "need", "want", "grip", "put", "find",
];

const NON_GRASP_VERBS: &[&str] = &[
    "tell",
    "say",
    "sing",
    "explain",
    "describe",
    "count",
    "dance",
    "talk",
    "speak",
    "stop",
    "wait",
    "repeat",
    "turn",
    "calculate",
    "translate",
    "write",
    "read",
    "show",
    "play",
];

/// Words that stand for "an object" without saying which.
const GENERIC: &[&str] = &[
    "thing",
    "object",
    "item",
    "one",
    "something",
    "anything",
    "whatever",
    "stuff",
    "piece",
    "part",
    "component",
    "it",
    "ones",
    "things",
    "objects",
    "items",
    "everything",
];

/// Words that name the view or the table, not an object ("top of the picture").
const SCENE_WORDS: &[&str] = &[
    "table",
    "picture",
    "image",
    "photo",
    "scene",
    "screen",
    "view",
    "frame",
    "camera",
    "workspace",
    "tray",
    "desk",
    "board",
    "me",
    "you",
    "us",
    "robot",
    "surface",
    "bin",
];

const COLOURS: &[&str] = &[
    "red", "green", "blue", "yellow", "orange", "purple", "pink", "black", "white", "grey",
    "brown", "tan", "beige", "teal", "cyan", "amber", "gold", "silver", "clear",
];

/// Spelling variants folded onto one word before anything else.
const ALIASES: &[(&str, &str)] = &[
    ("gray", "grey"),
    ("violet", "purple"),
    ("golden", "gold"),
    ("transparent", "clear"),
    ("navy", "blue"),
    ("maroon", "red"),
    ("magenta", "pink"),
    ("turquoise", "cyan"),
    ("metallic", "metal"),
    ("steel", "metal"),
    ("iron", "metal"),
    ("aluminium", "metal"),
    ("aluminum", "metal"),
    ("wooden", "wood"),
    ("cloth", "fabric"),
    ("textile", "fabric"),
    ("porcelain", "ceramic"),
    ("cylindrical", "cylinder"),
    ("spherical", "sphere"),
    ("centre", "center"),
    ("central", "center"),
    ("colour", "color"),
    ("flavour", "flavor"),
    ("knives", "knife"),
    ("leaves", "leaf"),
    ("children", "child"),
    ("kids", "kid"),
    ("upper", "top"),
    ("lower", "bottom"),
    ("rear", "back"),
    ("leftmost", "left"),
    ("rightmost", "right"),
    ("topmost", "top"),
    ("uppermost", "top"),
    ("bottommost", "bottom"),
    ("lowest", "bottom"),
    ("middle", "center"),
    ("closest", "nearest"),
    ("closer", "nearest"),
    ("nearer", "nearest"),
    ("furthest", "farthest"),
    ("farther", "farthest"),
    ("further", "farthest"),
    ("thx", "thanks"),
    ("ty", "thanks"),
];

/// (colour of the object, instruction colours that are near enough).
const NEAR_COLOURS: &[(&str, &[&str])] = &[
    ("teal", &["green", "blue", "cyan"]),
    ("cyan", &["blue", "green", "teal"]),
    ("amber", &["orange", "brown", "yellow"]),
    ("tan", &["brown", "beige"]),
    ("beige", &["tan", "brown", "white"]),
    ("gold", &["yellow"]),
    ("silver", &["grey"]),
    ("pink", &["red", "purple"]),
    ("purple", &["pink"]),
];

const MATERIALS: &[&str] = &[
    "plastic",
    "metal",
    "wood",
    "glass",
    "cardboard",
    "paper",
    "rubber",
    "fabric",
    "mesh",
    "ceramic",
    "foam",
];

/// Synonym groups of object nouns; a word may be in several.
const SYNONYMS: &[&[&str]] = &[
    &["mug", "cup", "teacup", "tumbler"],
    &["bottle", "flask"],
    &["jar", "pot"],
    &["can", "tin", "canister"],
    &[
        "box", "carton", "package", "packet", "pack", "crate", "case", "parcel",
    ],
    &["ball", "sphere", "orb"],
    &["flashlight", "torch", "lamp", "lantern"],
    &["scissors", "shears"],
    &["marker", "pen", "pencil", "highlighter"],
    &["bowl", "dish", "basin"],
    &["plate", "platter"],
    &["clamp", "clip", "vise", "vice", "clasp"],
    &["block", "cube", "brick"],
    &["bar", "rod", "stick", "beam"],
    &["tube", "pipe", "hose"],
    &["cylinder", "tube"],
    &["drill", "driller"],
    &["hammer", "mallet"],
    &["figure", "figurine", "doll"],
    &["toy", "plaything"],
    &["bracket", "brace", "mount"],
    &["puff", "sponge", "loofah", "scrubber"],
    &["plush", "stuffed", "teddy", "plushie", "cuddly"],
    &["wrench", "spanner"],
    &["knife", "blade"],
    &["phone", "smartphone", "cellphone", "mobile"],
    &["remote", "controller"],
    &["key", "keys"],
    &["book", "notebook"],
    &["opener"],
    &["cracker", "biscuit", "cheezit"],
    &["pill", "tablet", "medicine", "medication"],
    &["spice", "seasoning"],
    &["apple"],
    &["banana"],
];

/// Category words and the object words they cover.
const HYPERNYMS: &[(&[&str], &[&str])] = &[
    (
        &["container", "vessel", "receptacle"],
        &[
            "cup", "mug", "bowl", "bottle", "jar", "can", "box", "tin", "pot", "glass", "jug",
            "pitcher", "vase", "basket", "tub",
        ],
    ),
    (
        &["fruit"],
        &[
            "fruit",
            "apple",
            "banana",
            "orange",
            "pear",
            "lemon",
            "lime",
            "peach",
            "plum",
            "grape",
            "strawberry",
            "mango",
            "kiwi",
        ],
    ),
    (
        &["food", "snack", "meal", "edible"],
        &[
            "food",
            "fruit",
            "apple",
            "banana",
            "orange",
            "pear",
            "lemon",
            "cracker",
            "biscuit",
            "cookie",
            "chip",
            "soup",
            "sugar",
            "mustard",
            "ketchup",
            "pepper",
            "salt",
            "spice",
            "cereal",
            "bread",
            "cheese",
            "snack",
            "candy",
            "chocolate",
            "cheezit",
        ],
    ),
    (
        &["tool", "instrument"],
        &[
            "tool",
            "drill",
            "hammer",
            "mallet",
            "clamp",
            "screwdriver",
            "wrench",
            "spanner",
            "scissors",
            "opener",
            "pliers",
            "saw",
            "knife",
            "tape",
            "ruler",
        ],
    ),
    (
        &["toy"],
        &[
            "toy", "ball", "figure", "doll", "shark", "elephant", "octopus", "plush", "teddy",
            "puzzle",
        ],
    ),
    (
        &["animal", "creature"],
        &[
            "animal", "shark", "elephant", "octopus", "fish", "dog", "cat", "bear", "duck", "bird",
            "horse", "dinosaur",
        ],
    ),
    (
        &["utensil", "cutlery"],
        &["fork", "spoon", "knife", "chopstick"],
    ),
    (
        &["drink", "beverage"],
        &[
            "bottle", "can", "juice", "soda", "water", "coffee", "tea", "milk",
        ],
    ),
];

/// Purpose and situation words and the object words they call for.
const FUNCTIONS: &[(&[&str], &[&str])] = &[
    (
        &["drink", "sip", "thirsty"],
        &["cup", "mug", "glass", "tumbler"],
    ),
    (
        &[
            "water", "liquid", "pour", "fill", "contain", "milk", "juice", "coffee", "tea",
        ],
        &[
            "cup", "mug", "bowl", "bottle", "jar", "glass", "jug", "pitcher", "vase", "pot",
            "kettle",
        ],
    ),
    (
        &["light", "illuminate", "shine", "bright", "see"],
        &["flashlight", "torch", "lamp", "light", "lantern"],
    ),
    (
        &[
            "eat",
            "hungry",
            "snack",
            "lunch",
            "breakfast",
            "dinner",
            "starving",
            "food",
        ],
        &[
            "food", "fruit", "apple", "banana", "orange", "pear", "cracker", "biscuit", "cookie",
            "soup", "sugar", "cereal", "bread", "snack", "candy", "cheezit",
        ],
    ),
    (
        &["cut", "trim", "snip"],
        &["scissors", "knife", "blade", "cutter"],
    ),
    (
        &["write", "draw", "note", "sign", "scribble"],
        &["pen", "pencil", "marker"],
    ),
    (
        &[
            "clamp", "fasten", "squeeze", "clip", "pinch", "attach", "together",
        ],
        &["clamp", "clip", "clamps"],
    ),
    (
        &["pound", "hammer", "nail", "hit", "knock", "smash"],
        &["hammer", "mallet", "pounding"],
    ),
    (&["hole", "drill", "bore"], &["drill", "holes"]),
    (&["screw", "unscrew"], &["screwdriver", "drill"]),
    (
        &["wash", "bath", "bathe", "shower", "scrub", "clean", "soap"],
        &["bath", "bathing", "sponge", "puff", "soap", "loofah"],
    ),
    (
        &["play", "fun", "child", "kid", "baby", "game"],
        &["toy", "ball", "doll", "figure", "plush"],
    ),
    (&["catch", "throw", "kick", "bounce", "roll"], &["ball"]),
    (&["paint", "sweep", "bristle"], &["brush", "bristles"]),
    (&["open"], &["opener", "opens"]),
    (&["cereal", "soup"], &["bowl"]),
    (
        &[
            "medicine", "headache", "sick", "pain", "cough", "ill", "fever", "pill",
        ],
        &["pill", "pills", "medicine", "tablet"],
    ),
    (
        &["season", "spice", "flavor", "salt"],
        &["spice", "pepper", "salt", "seasoning"],
    ),
    (
        &["soft", "squishy", "fluffy", "cuddle", "hug"],
        &[
            "soft", "plush", "furry", "sponge", "puff", "foam", "stuffed",
        ],
    ),
    (&["sweet"], &["sugar", "candy"]),
];

/// Words that keep their final "s" or "ing" / "ed".
const KEEP_FORM: &[&str] = &[
    "scissors",
    "glasses",
    "pliers",
    "tongs",
    "this",
    "is",
    "was",
    "has",
    "bus",
    "gas",
    "glass",
    "grass",
    "class",
    "less",
    "plus",
    "yes",
    "us",
    "thus",
    "series",
    "species",
    "clothes",
    "thanks",
    "keys",
    "string",
    "ring",
    "thing",
    "king",
    "something",
    "anything",
    "nothing",
    "spring",
    "ceiling",
    "building",
    "sing",
    "bring",
    "everything",
    "morning",
    "evening",
    "red",
    "need",
    "speed",
    "seed",
    "feed",
    "bleed",
    "hundred",
    "shed",
    "bed",
    "its",
    "lens",
    "octopus",
    "cactus",
    "bristles",
];

struct Lexicon {
    synonyms: Vec<Vec<String>>,
    hypernyms: Vec<(Vec<String>, Vec<String>)>,
    functions: Vec<(Vec<String>, Vec<String>)>,
}

fn lexicon() -> &'static Lexicon {
    static LEX: OnceLock<Lexicon> = OnceLock::new();
    LEX.get_or_init(|| {
        let st = |ws: &[&str]| ws.iter().map(|w| stem(w)).collect::<Vec<_>>();
        Lexicon {
            synonyms: SYNONYMS.iter().map(|g| st(g)).collect(),
            hypernyms: HYPERNYMS.iter().map(|(a, b)| (st(a), st(b))).collect(),
            functions: FUNCTIONS.iter().map(|(a, b)| (st(a), st(b))).collect(),
        }
    })
}

fn alias(w: &str) -> &str {
    ALIASES
        .iter()
        .find(|(from, _)| *from == w)
        .map(|(_, to)| *to)
        .unwrap_or(w)
}

/// Folds spelling variants, plurals and -ing / -ed endings, so both sides of a
/// comparison reduce the same way ("pills" = "pill", "bathing" = "bath").
fn stem(word: &str) -> String {
    let w = alias(word);
    if KEEP_FORM.contains(&w) || w.len() <= 3 {
        return w.to_string();
    }
    let mut s = w.to_string();
    if s.ends_with("ies") && s.len() > 4 {
        s.truncate(s.len() - 3);
        s.push('y');
    } else if ["ches", "shes", "xes", "sses", "zes", "oes"]
        .iter()
        .any(|e| s.ends_with(e))
    {
        s.truncate(s.len() - 2);
    } else if s.ends_with('s') && !s.ends_with("ss") && !s.ends_with("us") && !s.ends_with("is") {
        s.truncate(s.len() - 1);
    }
    let undouble = |s: &mut String| {
        let b = s.as_bytes();
        let n = b.len();
        if n >= 2 && b[n - 1] == b[n - 2] && !matches!(b[n - 1], b'l' | b's' | b'e' | b'o') {
            s.truncate(n - 1);
        }
    };
    if s.ends_with("ing") && s.len() > 5 {
        s.truncate(s.len() - 3);
        undouble(&mut s);
    } else if s.ends_with("ed") && s.len() > 4 {
        s.truncate(s.len() - 2);
        undouble(&mut s);
    }
    if s.ends_with('e') && s.len() > 4 {
        s.truncate(s.len() - 1);
    }
    s
}

fn is_colour(raw: &str) -> bool {
    COLOURS.contains(&alias(raw))
}

fn is_material(raw: &str) -> bool {
    MATERIALS.contains(&alias(raw))
}

fn is_generic(raw: &str) -> bool {
    GENERIC.contains(&raw)
}

/// Every stem the lexicon relates to `w` by synonymy (including `w`).
fn synonyms_of(w: &str) -> Vec<&'static str> {
    let mut out: Vec<&'static str> = Vec::new();
    for g in &lexicon().synonyms {
        if g.iter().any(|x| x == w) {
            out.extend(g.iter().map(|s| s.as_str()));
        }
    }
    out
}

fn related(table: &'static [(Vec<String>, Vec<String>)], w: &str) -> Vec<&'static str> {
    let mut out = Vec::new();
    for (keys, targets) in table {
        if keys.iter().any(|k| k == w) {
            out.extend(targets.iter().map(|s| s.as_str()));
        }
    }
    out
}

// ---------------------------------------------------------------------------------
// Tokens and the parse

#[derive(Debug, Clone)]
struct Tok {
    /// Lowercase, aliased; "can" used as a verb becomes "can!".
    raw: String,
    stem: String,
    clause: usize,
}

fn tokenize(text: &str) -> Vec<Tok> {
    let mut out: Vec<Tok> = Vec::new();
    let mut clause = 0usize;
    let mut word = String::new();
    let lower = text.to_lowercase().replace(['\u{2019}', '\''], "");
    let push = |w: &mut String, clause: usize, out: &mut Vec<Tok>| {
        if !w.is_empty() {
            let raw = alias(w).to_string();
            out.push(Tok {
                stem: stem(&raw),
                raw,
                clause,
            });
            w.clear();
        }
    };
    for ch in lower.chars() {
        if ch.is_alphanumeric() {
            word.push(ch);
        } else {
            push(&mut word, clause, &mut out);
            if matches!(ch, ',' | '.' | ';' | '!' | '?' | ':') {
                clause += 1;
            }
        }
    }
    push(&mut word, clause, &mut out);
    // "can" as a verb ("that can hold water", "can you ...").
    let pron = [
        "i",
        "you",
        "we",
        "they",
        "he",
        "she",
        "it",
        "that",
        "which",
        "who",
        "what",
        "something",
        "anything",
        "thing",
        "robot",
        "one",
    ];
    for i in 0..out.len() {
        if out[i].raw != "can" {
            continue;
        }
        let prev = i.checked_sub(1).map(|j| out[j].raw.as_str());
        let next = out.get(i + 1).map(|t| t.raw.as_str());
        let modal = prev.is_none_or(|p| pron.contains(&p))
            || next.is_some_and(|n| {
                pron.contains(&n)
                    || GRASP_VERBS.contains(&n)
                    || [
                        "be", "hold", "help", "do", "see", "contain", "carry", "cut", "open",
                    ]
                    .contains(&n)
            });
        if modal {
            out[i].raw = "can!".into();
            out[i].stem = "can!".into();
        }
    }
    // "light blue": a shade, not a lamp.
    let n = out.len();
    for i in 0..n.saturating_sub(1) {
        if (out[i].raw == "light" || out[i].raw == "dark") && is_colour(&out[i + 1].raw) {
            let shade = out[i].raw.clone();
            out[i].raw = format!("{shade}!");
            out[i].stem = out[i].raw.clone();
        }
    }
    out
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Dir {
    Left,
    Right,
    Top,
    Bottom,
    Center,
    Front,
    Back,
    Nearest,
    Farthest,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Sup {
    Largest,
    Smallest,
    Longest,
    Shortest,
    Tallest,
    Widest,
    Thinnest,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum RelKind {
    LeftOf,
    RightOf,
    Above,
    Below,
    Behind,
    InFrontOf,
    Near,
    Between,
}

/// A noun phrase: head noun (None = generic), modifiers, hard colour/material groups.
#[derive(Debug, Clone, Default)]
struct Np {
    head: Option<String>,
    head_raw: Option<String>,
    modifiers: Vec<String>,
    /// Each group is "any of" (from "red or blue"); all groups must hold.
    colours: Vec<Vec<String>>,
    materials: Vec<Vec<String>>,
    /// "it" / "that one": the previous target.
    pronoun: bool,
    words: Vec<String>,
}

impl Np {
    fn is_empty(&self) -> bool {
        self.head.is_none()
            && self.modifiers.is_empty()
            && self.colours.is_empty()
            && self.materials.is_empty()
    }
    fn describe(&self) -> String {
        let w: Vec<&str> = self
            .words
            .iter()
            .map(|s| s.as_str())
            .filter(|w| !["the", "a", "an", "my", "your", "some"].contains(w))
            .collect();
        if w.is_empty() {
            "that".into()
        } else {
            w.join(" ")
        }
    }
}

#[derive(Debug, Clone)]
struct Relation {
    kind: RelKind,
    refs: Vec<Np>,
}

#[derive(Debug, Clone, Default)]
struct Parsed {
    has_verb: bool,
    target: Np,
    /// Soft words: purpose clauses, other clauses.
    context: Vec<String>,
    dirs: Vec<Dir>,
    superlatives: Vec<Sup>,
    /// Plain size adjectives ("small"), used only to break remaining ties.
    size_hints: Vec<Sup>,
    relations: Vec<Relation>,
    other: bool,
    ordinal: Option<Ordinal>,
    /// Content words anywhere (not stop words), for the irrelevance check.
    content: Vec<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Ordinal {
    Nth(usize),
    Last,
}

fn sup_of(raw: &str) -> Option<(Sup, bool)> {
    Some(match raw {
        "largest" | "biggest" | "hugest" | "greatest" => (Sup::Largest, true),
        "big" | "large" | "huge" | "bigger" | "larger" => (Sup::Largest, false),
        "smallest" | "tiniest" | "littlest" => (Sup::Smallest, true),
        "small" | "tiny" | "little" | "smaller" | "mini" => (Sup::Smallest, false),
        "longest" => (Sup::Longest, true),
        "long" | "longer" => (Sup::Longest, false),
        "shortest" => (Sup::Shortest, true),
        "short" | "shorter" => (Sup::Shortest, false),
        "tallest" | "highest" => (Sup::Tallest, true),
        "tall" | "taller" | "high" => (Sup::Tallest, false),
        "widest" | "fattest" => (Sup::Widest, true),
        "wide" | "fat" => (Sup::Widest, false),
        "thinnest" | "narrowest" | "slimmest" => (Sup::Thinnest, true),
        "thin" | "narrow" | "slim" | "skinny" => (Sup::Thinnest, false),
        _ => return None,
    })
}

fn dir_of(raw: &str) -> Option<Dir> {
    Some(match raw {
        "left" => Dir::Left,
        "right" => Dir::Right,
        "top" => Dir::Top,
        "bottom" => Dir::Bottom,
        "center" => Dir::Center,
        "front" => Dir::Front,
        "back" | "behind" => Dir::Back,
        "nearest" => Dir::Nearest,
        "farthest" => Dir::Farthest,
        _ => return None,
    })
}

fn ordinal_of(raw: &str) -> Option<Ordinal> {
    Some(match raw {
        "first" | "1st" => Ordinal::Nth(0),
        "second" | "2nd" => Ordinal::Nth(1),
        "third" | "3rd" => Ordinal::Nth(2),
        "fourth" | "4th" => Ordinal::Nth(3),
        "fifth" | "5th" => Ordinal::Nth(4),
        "last" => Ordinal::Last,
        _ => return None,
    })
}

/// Words that end the target phrase (what follows is a clause or a place).
const NP_END: &[&str] = &[
    "with",
    "to",
    "for",
    "from",
    "made",
    "that",
    "which",
    "who",
    "so",
    "is",
    "are",
    "can!",
    "on",
    "in",
    "at",
    "of",
    "by",
    "near",
    "next",
    "beside",
    "besides",
    "behind",
    "between",
    "above",
    "below",
    "under",
    "underneath",
    "beneath",
    "into",
    "onto",
    "please",
    "and",
    "or",
    "if",
    "because",
    "as",
    "where",
    "when",
];

/// Reads a noun phrase from `i` up to an NP-ending word; returns it and the next index.
fn read_np(toks: &[Tok], mut i: usize, stop_at_and: bool) -> (Np, usize) {
    let mut np = Np::default();
    let mut seq: Vec<(String, String, bool)> = Vec::new(); // (raw, stem, generic)
    let clause = toks.get(i).map(|t| t.clause);
    let mut pending_or = false;
    while i < toks.len() && Some(toks[i].clause) == clause {
        let t = &toks[i];
        let r = t.raw.as_str();
        if r == "or" && (!np.colours.is_empty() || !np.materials.is_empty()) {
            pending_or = true;
            i += 1;
            continue;
        }
        if r == "and" && !stop_at_and {
            i += 1;
            continue;
        }
        if NP_END.contains(&r) && !seq.is_empty() || (r == "and" && stop_at_and) {
            break;
        }
        if NP_END.contains(&r) && !["that", "which", "who"].contains(&r) {
            // Nothing read yet: skip leading prepositions ("to the left of").
            if r == "of" || r == "to" || r == "the" {
                i += 1;
                continue;
            }
            break;
        }
        np.words.push(r.to_string());
        if r == "it" || r == "that" || r == "this" || r == "them" {
            np.pronoun = true;
        } else if is_colour(r) || is_material(r) {
            let group = if is_colour(r) {
                &mut np.colours
            } else {
                &mut np.materials
            };
            let v = alias(r).to_string();
            match (pending_or, group.last_mut()) {
                (true, Some(g)) => g.push(v),
                _ => group.push(vec![v]),
            }
            pending_or = false;
        } else if dir_of(r).is_some() || sup_of(r).is_some() || ordinal_of(r).is_some() {
            // handled by the caller's scan
        } else if ["other", "another", "else", "different"].contains(&r) {
        } else if is_generic(r) {
            seq.push((r.to_string(), t.stem.clone(), true));
        } else if !STOP.contains(&r) && !r.ends_with('!') {
            seq.push((r.to_string(), t.stem.clone(), false));
        }
        i += 1;
    }
    if let Some((raw, st, false)) = seq.last().cloned() {
        np.head = Some(st);
        np.head_raw = Some(raw);
        seq.pop();
    }
    np.modifiers = seq
        .into_iter()
        .filter(|(_, _, g)| !g)
        .map(|(_, s, _)| s)
        .collect();
    (np, i)
}

fn parse(toks: &[Tok]) -> Parsed {
    let mut p = Parsed::default();
    let raws: Vec<&str> = toks.iter().map(|t| t.raw.as_str()).collect();
    let is_verb = |i: usize| {
        let r = raws[i];
        if r == "like" {
            return i > 0 && (raws[i - 1] == "would" || raws[i - 1] == "id");
        }
        GRASP_VERBS.contains(&r)
    };
    let verb = (0..toks.len()).rev().find(|&i| is_verb(i));
    p.has_verb = verb.is_some();
    let main_clause = match verb {
        Some(v) => toks[v].clause,
        None => toks
            .iter()
            .rev()
            .find(|t| !STOP.contains(&t.raw.as_str()))
            .map(|t| t.clause)
            .unwrap_or(0),
    };
    let mut start = match verb {
        Some(v) => v + 1,
        None => toks
            .iter()
            .position(|t| t.clause == main_clause)
            .unwrap_or(0),
    };
    // Particles after the verb.
    while start < toks.len()
        && toks[start].clause == main_clause
        && ["up", "me", "us", "out", "over", "down", "the", "a", "an"].contains(&raws[start])
    {
        start += 1;
    }
    for t in toks {
        if !STOP.contains(&t.raw.as_str()) && !t.raw.ends_with('!') {
            p.content.push(t.raw.clone());
        }
    }

    // Scan the whole instruction for place words, superlatives, follow-up words.
    let mut consumed = vec![false; toks.len()];
    let mut i = 0;
    while i < toks.len() {
        let r = raws[i];
        let next = raws.get(i + 1).copied();
        let rel = match r {
            "between" => Some((RelKind::Between, i + 1)),
            "left" if next == Some("of") => Some((RelKind::LeftOf, i + 2)),
            "right" if next == Some("of") => Some((RelKind::RightOf, i + 2)),
            "next" | "close" | "nearest" if next == Some("to") => Some((RelKind::Near, i + 2)),
            "beside" | "besides" | "near" | "nearby" => Some((RelKind::Near, i + 1)),
            "behind" => Some((RelKind::Behind, i + 1)),
            "front" if next == Some("of") => Some((RelKind::InFrontOf, i + 2)),
            "above" | "over" => Some((RelKind::Above, i + 1)),
            "below" | "under" | "underneath" | "beneath" => Some((RelKind::Below, i + 1)),
            "top" if next == Some("of") => Some((RelKind::Above, i + 2)),
            "bottom" if next == Some("of") => Some((RelKind::Below, i + 2)),
            _ => None,
        };
        if let Some((kind, from)) = rel {
            let (np1, mut j) = read_np(toks, from, kind == RelKind::Between);
            let mut refs = vec![np1];
            if kind == RelKind::Between && raws.get(j) == Some(&"and") {
                let (np2, k) = read_np(toks, j + 1, false);
                refs.push(np2);
                j = k;
            }
            let scene_ref = refs.iter().all(|n| {
                n.head_raw
                    .as_deref()
                    .is_some_and(|h| SCENE_WORDS.contains(&h))
                    || (n.is_empty() && !n.pronoun)
            });
            for c in consumed.iter_mut().take(j).skip(i) {
                *c = true;
            }
            if scene_ref {
                // "top of the picture", "closest to me", "behind" alone: a place.
                let d = match kind {
                    RelKind::LeftOf => Some(Dir::Left),
                    RelKind::RightOf => Some(Dir::Right),
                    RelKind::Above => Some(Dir::Top),
                    RelKind::Below => Some(Dir::Bottom),
                    RelKind::Behind => Some(Dir::Back),
                    RelKind::InFrontOf => Some(Dir::Front),
                    RelKind::Near => Some(Dir::Nearest),
                    RelKind::Between => None,
                };
                p.dirs.extend(d);
                // "top of ..." / "bottom of ..." / "left of ..." scanned words.
            } else {
                p.relations.push(Relation { kind, refs });
            }
            i = j.max(i + 1);
            continue;
        }
        if let Some(d) = dir_of(r) {
            // "back" as in "bring it back" is no place.
            let is_place = !(r == "back" && i > 0 && is_verb(i - 1));
            if is_place {
                p.dirs.push(d);
            }
            consumed[i] = true;
        } else if let Some((s, strict)) = sup_of(r) {
            if strict {
                p.superlatives.push(s);
                consumed[i] = true;
            } else {
                p.size_hints.push(s);
            }
        } else if let Some(o) = ordinal_of(r) {
            p.ordinal = Some(o);
            consumed[i] = true;
        } else if ["other", "another", "else", "different"].contains(&r) {
            p.other = true;
            consumed[i] = true;
        }
        i += 1;
    }

    // The target phrase, then "with ..." words, then the rest as context.
    let kept: Vec<Tok> = toks
        .iter()
        .zip(&consumed)
        .filter(|(_, c)| !**c)
        .map(|(t, _)| t.clone())
        .collect();
    let kept_start = toks
        .iter()
        .zip(&consumed)
        .take(start)
        .filter(|(_, c)| !**c)
        .count();
    let (target, mut j) = read_np(&kept, kept_start, false);
    p.target = target;
    let mut in_with = false;
    while j < kept.len() {
        let t = &kept[j];
        let r = t.raw.as_str();
        if t.clause != main_clause {
            if !STOP.contains(&r) && !r.ends_with('!') && !is_generic(r) {
                p.context.push(t.stem.clone());
            }
            j += 1;
            continue;
        }
        if r == "with" {
            in_with = true;
        } else if NP_END.contains(&r) && r != "and" && r != "or" {
            in_with = false;
        }
        if is_colour(r) || is_material(r) {
            let group = if is_colour(r) {
                &mut p.target.colours
            } else {
                &mut p.target.materials
            };
            let v = alias(r).to_string();
            let prev_or = j > 0 && kept[j - 1].raw == "or";
            match (prev_or, group.last_mut()) {
                (true, Some(g)) => g.push(v),
                _ => group.push(vec![v]),
            }
        } else if !STOP.contains(&r) && !r.ends_with('!') && !is_generic(r) {
            if in_with {
                p.target.modifiers.push(t.stem.clone());
            } else {
                p.context.push(t.stem.clone());
            }
        }
        j += 1;
    }
    // Words of other clauses before the target phrase.
    for t in kept.iter().take(kept_start) {
        let r = t.raw.as_str();
        if !STOP.contains(&r) && !r.ends_with('!') && !is_generic(r) && !GRASP_VERBS.contains(&r) {
            p.context.push(t.stem.clone());
        }
    }
    p
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Smalltalk {
    Identity,
    Greeting,
    Thanks,
    Other,
}

/// `Some` when the instruction is not a grasp request.
fn irrelevant_kind(toks: &[Tok], p: &Parsed, scene: &Scene) -> Option<Smalltalk> {
    let raws: Vec<&str> = toks.iter().map(|t| t.raw.as_str()).collect();
    let text = format!(" {} ", raws.join(" ").replace('!', ""));
    let has = |s: &str| text.contains(&format!(" {s} "));
    let identity = [
        "who are you",
        "what are you",
        "your name",
        "what can you do",
        "what do you do",
        "introduce yourself",
        "about yourself",
        "what are you capable",
        "how do you work",
        "what is your purpose",
        "who made you",
        "who built you",
        "are you a robot",
    ];
    if raws.is_empty() {
        return Some(Smalltalk::Other);
    }
    if p.has_verb {
        return None;
    }
    if identity.iter().any(|s| has(s)) || raws == ["help"] {
        return Some(Smalltalk::Identity);
    }
    // Does anything point at an object of this scene (or at a place)?
    let vocab: Vec<ObjVocab> = scene.meta.objects.iter().map(ObjVocab::new).collect();
    let names_object = toks.iter().any(|t| {
        let r = t.raw.as_str();
        !STOP.contains(&r)
            && !r.ends_with('!')
            && (is_colour(r)
                || is_material(r)
                || vocab.iter().any(|v| v.tier(&t.stem) > 0)
                || synonyms_of(&t.stem).len() > 1
                || known_noun(&t.stem))
    }) || !p.dirs.is_empty()
        || !p.relations.is_empty()
        || !p.superlatives.is_empty()
        || p.other
        || p.ordinal.is_some();
    let greeting = [
        "hi",
        "hello",
        "hey",
        "hiya",
        "greetings",
        "howdy",
        "yo",
        "morning",
    ]
    .contains(&raws[0])
        || has("good morning")
        || has("good afternoon")
        || has("good evening")
        || has("how are you");
    let thanks = raws.iter().any(|r| {
        [
            "thanks",
            "thank",
            "cheers",
            "bye",
            "goodbye",
            "great",
            "nice",
            "perfect",
            "awesome",
            "excellent",
            "cool",
            "done",
        ]
        .contains(r)
    }) || has("good job")
        || has("well done")
        || has("thats all");
    if (greeting || thanks) && !names_object {
        return Some(if greeting {
            Smalltalk::Greeting
        } else {
            Smalltalk::Thanks
        });
    }
    if (greeting || thanks) && names_object {
        return None;
    }
    let question_start = [
        "what", "whats", "who", "whos", "why", "how", "when", "where", "wheres", "which", "is",
        "are", "do", "does", "did", "will", "can!", "should", "shall", "am", "was", "were",
        "could", "would",
    ];
    let first = raws
        .iter()
        .find(|r| !["please", "hey", "so", "and", "ok", "okay", "robot"].contains(r))
        .copied()
        .unwrap_or("");
    if question_start.contains(&first) || NON_GRASP_VERBS.contains(&first) {
        return Some(Smalltalk::Other);
    }
    if !names_object && p.target.is_empty() && !p.target.pronoun {
        // "something" alone is still a (vague) request.
        let vague_request = raws
            .iter()
            .any(|r| ["something", "anything", "thing", "object", "item", "one"].contains(r));
        if !vague_request {
            return Some(Smalltalk::Other);
        }
    }
    None
}

/// A noun the lexicon knows as an object (so "the banana" is a request even without
/// a verb, and an erroneous one where there is no banana).
fn known_noun(word: &str) -> bool {
    let lex = lexicon();
    lex.synonyms.iter().any(|g| g.iter().any(|w| w == word))
        || lex
            .hypernyms
            .iter()
            .any(|(k, t)| k.iter().chain(t).any(|w| w == word))
        || [
            "screwdriver",
            "pliers",
            "saw",
            "tape",
            "fork",
            "spoon",
            "wallet",
            "glass",
        ]
        .iter()
        .any(|w| stem(w) == word)
}

// ---------------------------------------------------------------------------------
// Objects: vocabulary and 3D

#[derive(Debug, Clone)]
struct ObjVocab {
    head: Option<String>,
    label_words: Vec<String>,
    attr_words: Vec<String>,
    /// (colour, darker): colours named in the label or attributes.
    colours: Vec<(String, Option<String>)>,
    materials: Vec<String>,
    all: HashSet<String>,
}

impl ObjVocab {
    fn new(o: &crate::scene::SceneObject) -> ObjVocab {
        let words = |s: &str| -> Vec<String> {
            s.to_lowercase()
                .replace('\'', "")
                .split(|c: char| !c.is_alphanumeric())
                .filter(|w| !w.is_empty())
                .map(|w| alias(w).to_string())
                .collect()
        };
        let mut v = ObjVocab {
            head: None,
            label_words: Vec::new(),
            attr_words: Vec::new(),
            colours: Vec::new(),
            materials: Vec::new(),
            all: HashSet::new(),
        };
        let note_colours = |ws: &[String], v: &mut ObjVocab| {
            for (k, w) in ws.iter().enumerate() {
                if is_colour(w) {
                    let shade = k
                        .checked_sub(1)
                        .map(|j| ws[j].as_str())
                        .filter(|p| *p == "dark" || *p == "light")
                        .map(str::to_string);
                    v.colours.push((w.clone(), shade));
                } else if is_material(w) {
                    v.materials.push(w.clone());
                }
            }
        };
        let label = words(&o.label);
        note_colours(&label, &mut v);
        let content: Vec<&String> = label
            .iter()
            .filter(|w| !STOP.contains(&w.as_str()) && !is_colour(w) && !is_material(w))
            .collect();
        if let Some((last, rest)) = content.split_last() {
            if !is_generic(last) {
                v.head = Some(stem(last));
            }
            v.label_words = rest
                .iter()
                .filter(|w| !is_generic(w))
                .map(|w| stem(w))
                .collect();
        }
        for a in &o.attributes {
            let ws = words(a);
            note_colours(&ws, &mut v);
            for w in &ws {
                if !STOP.contains(&w.as_str())
                    && !is_generic(w)
                    && !["for", "gives"].contains(&w.as_str())
                {
                    v.attr_words.push(stem(w));
                }
            }
        }
        v.all.extend(v.head.iter().cloned());
        v.all.extend(v.label_words.iter().cloned());
        v.all.extend(v.attr_words.iter().cloned());
        v.all.extend(label.iter().map(|w| stem(w)));
        // Category and function words cover objects by what they are, not by colour
        // ("fruit" covers an orange, not an orange drill).
        let plain: Vec<String> = COLOURS.iter().chain(MATERIALS).map(|w| stem(w)).collect();
        v.all.retain(|w| !plain.contains(w));
        v
    }

    /// How strongly the word `w` (a stem) names this object: 4 its head noun (or a
    /// synonym), 3 another label word, 2 an attribute, 1 a category or function word
    /// that covers it, 0 not at all.
    fn tier(&self, w: &str) -> u8 {
        self.tier_why(w).0
    }

    fn tier_why(&self, w: &str) -> (u8, &'static str) {
        let syn = synonyms_of(w);
        let same = |x: &String| x == w || syn.contains(&x.as_str());
        if self.head.as_ref().is_some_and(same) {
            return (
                4,
                if self.head.as_deref() == Some(w) {
                    "name"
                } else {
                    "synonym"
                },
            );
        }
        if self.label_words.iter().any(same) {
            return (3, "name");
        }
        if self.attr_words.iter().any(same) {
            return (2, "attribute");
        }
        let lex = lexicon();
        let covers = |targets: Vec<&str>| {
            targets.iter().any(|t| {
                self.all.contains(*t) || synonyms_of(t).iter().any(|s| self.all.contains(*s))
            })
        };
        if covers(related(&lex.hypernyms, w)) {
            return (1, "category");
        }
        if covers(related(&lex.functions, w)) {
            return (1, "function");
        }
        (0, "")
    }

    /// As [`Self::tier_why`] for a word of a purpose clause ("something to *drink*
    /// from"): a function word means its function, not its category.
    fn tier_why_purpose(&self, w: &str) -> (u8, &'static str) {
        let lex = lexicon();
        let fun = related(&lex.functions, w);
        if fun.is_empty() {
            return self.tier_why(w);
        }
        let (t, why) = self.tier_why(w);
        if t >= 2 {
            return (t, why);
        }
        let hit = fun
            .iter()
            .any(|t| self.all.contains(*t) || synonyms_of(t).iter().any(|s| self.all.contains(*s)));
        if hit { (1, "function") } else { (0, "") }
    }

    /// 2 exact colour, 1 near, 0 no colour known, None: a different colour.
    fn colour_match(&self, group: &[String]) -> Option<u8> {
        if self.colours.is_empty() {
            return Some(0);
        }
        let mut best = None;
        for want in group {
            for (c, shade) in &self.colours {
                let s = if c == want {
                    2
                } else if NEAR_COLOURS
                    .iter()
                    .any(|(o, near)| o == c && near.contains(&want.as_str()))
                    || (shade.as_deref() == Some("dark") && want == "black")
                    || (shade.as_deref() == Some("light") && want == "white")
                {
                    1
                } else {
                    continue;
                };
                best = best.max(Some(s));
            }
        }
        best
    }

    fn material_match(&self, group: &[String]) -> Option<u8> {
        if self.materials.is_empty() {
            return Some(0);
        }
        let near =
            |a: &str, b: &str| matches!((a, b), ("paper", "cardboard") | ("cardboard", "paper"));
        group
            .iter()
            .filter_map(|w| {
                self.materials
                    .iter()
                    .map(|m| {
                        if m == w {
                            2
                        } else if near(m, w) {
                            1
                        } else {
                            0
                        }
                    })
                    .max()
                    .filter(|s| *s > 0)
            })
            .max()
    }
}

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

fn locate_objects(scene: &Scene, with_height: bool) -> Vec<LocatedObject> {
    let cam = scene.camera();
    let depth = &scene.depth;
    let depths_in = |x1: u32, y1: u32, x2: u32, y2: u32| {
        let mut out = Vec::new();
        for v in y1..y2.min(depth.height) {
            for u in x1..x2.min(depth.width) {
                if let Some(z) = depth.z_m(u, v) {
                    out.push(z);
                }
            }
        }
        out
    };
    let plane = if with_height {
        let mut pts = Vec::new();
        let stride = 4;
        for v in (0..depth.height).step_by(stride) {
            for u in (0..depth.width).step_by(stride) {
                if let Some(z) = depth.z_m(u, v).filter(|z| *z > 0.05 && *z < 5.0) {
                    pts.push(cam.deproject(u as f64, v as f64, z));
                }
            }
        }
        fit_support_plane(&pts, 300, 0.008).map(|(p, _)| p)
    } else {
        None
    };
    scene
        .meta
        .objects
        .iter()
        .enumerate()
        .map(|(index, o)| {
            let b = o.bbox;
            let (w, h) = (b.width(), b.height());
            let mut zs = depths_in(b.x1 + w / 4, b.y1 + h / 4, b.x2 - w / 4, b.y2 - h / 4);
            if zs.is_empty() {
                zs = depths_in(b.x1, b.y1, b.x2, b.y2);
            }
            let z = median(&mut zs);
            let centre = (
                (b.x1 + b.x2) as f64 / 2.0 - 0.5,
                (b.y1 + b.y2) as f64 / 2.0 - 0.5,
            );
            let p_cam = z.map(|z| cam.deproject(centre.0, centre.1, z));
            let (position_m, frame) = match (&scene.t_base_cam, p_cam) {
                (Some(t), Some(p)) => (Some(t * p), "base"),
                (Some(_), None) => (None, "base"),
                (None, p) => (p, "camera"),
            };
            let height_m = plane.and_then(|pl| {
                let mut hs = Vec::new();
                for v in (b.y1..b.y2).step_by(2) {
                    for u in (b.x1..b.x2).step_by(2) {
                        if let Some(z) = depth.z_m(u, v) {
                            hs.push(pl.signed_distance_m(&cam.deproject(u as f64, v as f64, z)));
                        }
                    }
                }
                if hs.is_empty() {
                    return None;
                }
                hs.sort_by(f64::total_cmp);
                Some(hs[(hs.len() * 9 / 10).min(hs.len() - 1)].max(0.0))
            });
            LocatedObject {
                index,
                label: o.label.clone(),
                bbox: b,
                centre_px: centre,
                depth_m: z,
                position_m,
                frame,
                distance_m: p_cam.map(|p| p.coords.norm()).unwrap_or(f64::INFINITY),
                size_m: z.map(|z| (w as f64 * z / cam.fx, h as f64 * z / cam.fy)),
                height_m,
            }
        })
        .collect()
}

// ---------------------------------------------------------------------------------
// Resolution

struct Ctx<'a> {
    scene: &'a Scene,
    located: &'a [LocatedObject],
    vocab: Vec<ObjVocab>,
}

/// Outcome of filtering one noun phrase.
enum Filtered {
    Found(Vec<usize>, Vec<String>),
    Missing(String),
}

impl Ctx<'_> {
    fn label(&self, i: usize) -> &str {
        &self.scene.meta.objects[i].label
    }
    fn bbox(&self, i: usize) -> PixelBox {
        self.scene.meta.objects[i].bbox
    }
    fn index_of_box(&self, b: &PixelBox) -> Option<usize> {
        self.scene.meta.objects.iter().position(|o| o.bbox == *b)
    }
    fn previous_target(&self, prev: Option<&Verdict>) -> Option<usize> {
        let prev = prev?;
        if prev.kind != VerdictKind::Grasp {
            return None;
        }
        prev.box_px
            .as_ref()
            .and_then(|b| self.index_of_box(b))
            .or_else(|| {
                let t = prev.target.as_deref()?;
                self.scene.meta.objects.iter().position(|o| o.label == t)
            })
    }

    /// The objects of `pool` that `np` (plus soft `context` words) describes best.
    fn filter(&self, pool: &[usize], np: &Np, context: &[String], picking: bool) -> Filtered {
        let mut notes = Vec::new();
        let mut cand: Vec<usize> = pool.to_vec();
        if let Some(h) = &np.head {
            let tiers: Vec<(usize, u8, &'static str)> = cand
                .iter()
                .map(|&i| {
                    let (t, why) = self.vocab[i].tier_why(h);
                    (i, t, why)
                })
                .filter(|(_, t, _)| *t > 0)
                .collect();
            if tiers.is_empty() {
                return Filtered::Missing(np.describe());
            }
            let strong = tiers.iter().any(|(_, t, _)| *t >= 2);
            let keep: Vec<(usize, u8, &str)> = tiers
                .into_iter()
                .filter(|(_, t, _)| !strong || *t >= 2)
                .collect();
            let best = keep.iter().map(|(_, t, _)| *t).max().unwrap_or(0);
            // Without a place word to choose by, the plainest name wins.
            let keep: Vec<(usize, u8, &str)> = if picking {
                keep
            } else {
                keep.into_iter().filter(|(_, t, _)| *t == best).collect()
            };
            let raw = np.head_raw.clone().unwrap_or_else(|| h.clone());
            for (i, _, why) in &keep {
                if *why != "name" {
                    notes.push(format!("matched '{}' by {why} '{raw}'", self.label(*i)));
                }
            }
            cand = keep.into_iter().map(|(i, _, _)| i).collect();
        }
        let mut score: Vec<f64> = vec![0.0; cand.len()];
        // Colours and materials rule objects out; each match adds to the score.
        let colour = |i: usize, g: &[String]| self.vocab[i].colour_match(g);
        let material = |i: usize, g: &[String]| self.vocab[i].material_match(g);
        (cand, score) = keep_matching(cand, score, &np.colours, colour);
        (cand, score) = keep_matching(cand, score, &np.materials, material);
        if cand.is_empty() {
            return Filtered::Missing(np.describe());
        }
        let mut mod_hit = false;
        for w in &np.modifiers {
            for (k, &i) in cand.iter().enumerate() {
                let t = self.vocab[i].tier(w);
                if t > 0 {
                    mod_hit = true;
                    score[k] += t as f64;
                }
            }
        }
        let mut ctx_hit = false;
        for w in context {
            for (k, &i) in cand.iter().enumerate() {
                let (t, why) = self.vocab[i].tier_why_purpose(w);
                if t > 0 {
                    ctx_hit = true;
                    score[k] += t as f64;
                    if why != "name" {
                        notes.push(format!("'{}' fits '{w}' ({why})", self.label(i)));
                    }
                }
            }
        }
        if np.head.is_none() && !np.modifiers.is_empty() && !mod_hit && !ctx_hit {
            return Filtered::Missing(np.describe());
        }
        if np.head.is_none()
            && np.modifiers.is_empty()
            && !context.is_empty()
            && !ctx_hit
            && !picking
            && np.colours.is_empty()
            && np.materials.is_empty()
        {
            return Filtered::Missing(format!("something for '{}'", context.join(" ")));
        }
        let best = score.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let cand: Vec<usize> = cand
            .into_iter()
            .zip(&score)
            .filter(|(_, s)| **s >= best - 1e-9)
            .map(|(i, _)| i)
            .collect();
        notes.dedup();
        Filtered::Found(cand, notes)
    }

    fn resolve(&self, p: &Parsed, previous: Option<&Verdict>) -> Verdict {
        let all: Vec<usize> = (0..self.scene.meta.objects.len()).collect();
        if all.is_empty() {
            return self.erroneous("anything", "the scene has no labelled objects");
        }
        let prev_target = self.previous_target(previous);
        let clarify_pool: Option<Vec<usize>> = previous
            .filter(|v| v.kind == VerdictKind::Clarify && !v.candidates.is_empty())
            .map(|v| {
                v.candidates
                    .iter()
                    .filter_map(|b| self.index_of_box(b))
                    .collect()
            });
        let mut notes = Vec::new();

        // Follow-ups narrow the pool.
        let mut pool = all.clone();
        let mut from_clarify = false;
        if let (true, Some(t)) = (p.other, prev_target) {
            let prev = previous.unwrap();
            let listed: Vec<usize> = prev
                .candidates
                .iter()
                .filter_map(|b| self.index_of_box(b))
                .filter(|i| *i != t)
                .collect();
            let same_kind: Vec<usize> = match &self.vocab[t].head {
                Some(h) => all
                    .iter()
                    .copied()
                    .filter(|&i| i != t && self.vocab[i].tier(h) == 4)
                    .collect(),
                None => Vec::new(),
            };
            pool = if !listed.is_empty() {
                listed
            } else if !same_kind.is_empty() {
                same_kind
            } else {
                all.iter().copied().filter(|&i| i != t).collect()
            };
            notes.push(format!("'other': not the {}", self.label(t)));
        } else if let Some(cp) = clarify_pool.as_ref().filter(|cp| !cp.is_empty()) {
            pool = cp.clone();
            from_clarify = true;
        }

        // Ordinals after a clarify: the order it listed.
        if let (true, Some(o)) = (from_clarify, p.ordinal) {
            let k = match o {
                Ordinal::Nth(k) => k,
                Ordinal::Last => pool.len() - 1,
            };
            if let Some(&i) = pool.get(k) {
                return self.grasp(i, vec!["chosen by its place in the question".into()]);
            }
        }

        // "grab it" / "that one": the previous target.
        if p.target.pronoun
            && p.target.head.is_none()
            && p.target.modifiers.is_empty()
            && p.relations.is_empty()
            && p.dirs.is_empty()
            && !p.other
            && let Some(t) = prev_target
        {
            return self.grasp(t, vec!["'it': the previous target".into()]);
        }

        let picking = !p.dirs.is_empty()
            || !p.superlatives.is_empty()
            || !p.relations.is_empty()
            || p.ordinal.is_some();
        let mut result = self.select(p, &pool, prev_target, picking, notes.clone());
        if from_clarify && result.kind == VerdictKind::Erroneous {
            // Not about the objects asked about: a new request for the whole scene.
            result = self.select(p, &all, prev_target, picking, notes);
        }
        result
    }

    fn select(
        &self,
        p: &Parsed,
        pool: &[usize],
        prev_target: Option<usize>,
        picking: bool,
        mut notes: Vec<String>,
    ) -> Verdict {
        // Reference objects first: they are never the target.
        let all: Vec<usize> = (0..self.scene.meta.objects.len()).collect();
        let mut resolved: Vec<Vec<usize>> = Vec::new();
        for rel in &p.relations {
            let mut refs = Vec::new();
            for np in &rel.refs {
                if np.pronoun && np.is_empty() {
                    match prev_target {
                        Some(t) => refs.push(t),
                        None => return self.erroneous("what 'it' refers to", ""),
                    }
                    continue;
                }
                match self.filter(&all, np, &[], false) {
                    Filtered::Found(c, _) => refs.push(c[0]),
                    Filtered::Missing(what) => return self.erroneous(&what, ""),
                }
            }
            resolved.push(refs);
        }
        let pool: Vec<usize> = pool
            .iter()
            .copied()
            .filter(|i| !resolved.iter().flatten().any(|r| r == i))
            .collect();
        if pool.is_empty() {
            return self.erroneous("anything else", "");
        }
        let (mut cand, n) = match self.filter(&pool, &p.target, &p.context, picking) {
            Filtered::Found(c, n) => (c, n),
            Filtered::Missing(what) => return self.erroneous(&what, ""),
        };
        notes.extend(n);

        // Relations to reference objects.
        for (rel, refs) in p.relations.iter().zip(&resolved) {
            let c0 = |i: usize| self.located[i].centre_px;
            let z = |i: usize| self.located[i].depth_m;
            let r = refs[0];
            let (rx, ry) = c0(r);
            let keep = |i: usize| -> Option<f64> {
                let (x, y) = c0(i);
                let d = ((x - rx).powi(2) + (y - ry).powi(2)).sqrt();
                match rel.kind {
                    RelKind::LeftOf => (x < rx).then_some(d),
                    RelKind::RightOf => (x > rx).then_some(d),
                    RelKind::Above => (y < ry).then_some(d),
                    RelKind::Below => (y > ry).then_some(d),
                    RelKind::Behind => match (z(i), z(r)) {
                        (Some(a), Some(b)) => (a > b + 0.005).then_some(d),
                        _ => (y < ry).then_some(d),
                    },
                    RelKind::InFrontOf => match (z(i), z(r)) {
                        (Some(a), Some(b)) => (a + 0.005 < b).then_some(d),
                        _ => (y > ry).then_some(d),
                    },
                    RelKind::Near => Some(d),
                    RelKind::Between => {
                        let (bx, by) = c0(*refs.get(1).unwrap_or(&r));
                        let (dx, dy) = (bx - rx, by - ry);
                        let len2 = dx * dx + dy * dy;
                        if len2 < 1.0 {
                            return Some(d);
                        }
                        let t = ((x - rx) * dx + (y - ry) * dy) / len2;
                        let perp = ((x - rx) * dy - (y - ry) * dx).abs() / len2.sqrt();
                        (t > -0.15 && t < 1.15 && perp < 1.5 * len2.sqrt()).then_some(perp)
                    }
                }
            };
            let scored: Vec<(usize, f64)> = cand
                .iter()
                .filter_map(|&i| keep(i).map(|d| (i, d)))
                .collect();
            if scored.is_empty() {
                let names: Vec<String> = refs
                    .iter()
                    .map(|&i| format!("the {}", self.label(i)))
                    .collect();
                return self.erroneous(
                    &format!("anything {} {}", rel_words(rel.kind), join_and(&names)),
                    "",
                );
            }
            notes.push(format!(
                "{} {}",
                rel_words(rel.kind),
                refs.iter()
                    .map(|&i| self.label(i))
                    .collect::<Vec<_>>()
                    .join(" and ")
            ));
            let only_relation = p.dirs.is_empty() && p.superlatives.is_empty();
            if only_relation {
                cand = pick_min(&scored, self.tie_px());
            } else {
                cand = scored.into_iter().map(|(i, _)| i).collect();
            }
        }

        // Absolute place words, then superlatives.
        if !p.dirs.is_empty() && cand.len() > 1 {
            let values = self.place_values(&cand, &p.dirs);
            if p.superlatives.is_empty() {
                cand = match self.single_place(&cand, &p.dirs) {
                    Some((raw, tol)) => pick_min(&raw, tol),
                    None => pick_min(&values, 0.05),
                };
                notes.push(format!("by place: {}", dirs_words(&p.dirs)));
            } else {
                // A place and a superlative: the half on that side, then the superlative.
                let mut v: Vec<f64> = values.iter().map(|(_, x)| *x).collect();
                let m = median(&mut v).unwrap_or(0.5);
                cand = values
                    .into_iter()
                    .filter(|(_, x)| *x <= m)
                    .map(|(i, _)| i)
                    .collect();
            }
        }
        let sups: Vec<Sup> = if p.superlatives.is_empty() && cand.len() > 1 {
            p.size_hints.clone()
        } else {
            p.superlatives.clone()
        };
        if let (Some(s), true) = (sups.first().copied(), cand.len() > 1) {
            let vals: Vec<(usize, f64)> = cand.iter().map(|&i| (i, self.sup_value(i, s))).collect();
            let lo = vals.iter().map(|x| x.1).fold(f64::INFINITY, f64::min);
            let tol = lo.abs() * 0.05 + 1e-9;
            cand = vals
                .iter()
                .filter(|(_, v)| *v <= lo + tol)
                .map(|(i, _)| *i)
                .collect();
            notes.push(format!("by size: {}", sup_word(s)));
        }

        match cand.len() {
            0 => self.erroneous("anything like that", ""),
            1 => self.grasp(cand[0], notes),
            _ => self.clarify(&cand, p.target.head_raw.clone(), notes),
        }
    }

    fn tie_px(&self) -> f64 {
        let c = self.scene.camera();
        0.01 * c.width.max(c.height) as f64
    }

    /// One place word: its raw values (pixels or metres) and the tie tolerance.
    fn single_place(&self, cand: &[usize], dirs: &[Dir]) -> Option<(Vec<(usize, f64)>, f64)> {
        let d = dirs[0];
        if dirs.iter().any(|x| *x != d) || d == Dir::Center {
            return None;
        }
        let vals = cand
            .iter()
            .map(|&i| {
                let o = &self.located[i];
                let z = o.depth_m.unwrap_or(f64::INFINITY);
                let v = match d {
                    Dir::Left => o.centre_px.0,
                    Dir::Right => -o.centre_px.0,
                    Dir::Top => o.centre_px.1,
                    Dir::Bottom => -o.centre_px.1,
                    Dir::Front => z,
                    Dir::Back => -z,
                    Dir::Nearest => o.distance_m,
                    Dir::Farthest => -o.distance_m,
                    Dir::Center => 0.0,
                };
                (i, v)
            })
            .collect();
        let tol = match d {
            Dir::Front | Dir::Back | Dir::Nearest | Dir::Farthest => 0.003,
            _ => self.tie_px(),
        };
        Some((vals, tol))
    }

    /// Lower is better for each place word; words combine ("top left") after scaling
    /// each to the candidates' spread.
    fn place_values(&self, cand: &[usize], dirs: &[Dir]) -> Vec<(usize, f64)> {
        let mut total = vec![0.0; cand.len()];
        let mut seen = Vec::new();
        for &d in dirs {
            if seen.contains(&d) {
                continue;
            }
            seen.push(d);
            let raw: Vec<f64> = cand
                .iter()
                .map(|&i| {
                    let o = &self.located[i];
                    let (x, y) = o.centre_px;
                    let z = o.depth_m.unwrap_or(f64::INFINITY);
                    match d {
                        Dir::Left => x,
                        Dir::Right => -x,
                        Dir::Top => y,
                        Dir::Bottom => -y,
                        Dir::Front => z,
                        Dir::Back => -z,
                        Dir::Nearest => o.distance_m,
                        Dir::Farthest => -o.distance_m,
                        Dir::Center => 0.0,
                    }
                })
                .collect();
            let raw = if d == Dir::Center {
                let n = cand.len() as f64;
                let mx = cand
                    .iter()
                    .map(|&i| self.located[i].centre_px.0)
                    .sum::<f64>()
                    / n;
                let my = cand
                    .iter()
                    .map(|&i| self.located[i].centre_px.1)
                    .sum::<f64>()
                    / n;
                cand.iter()
                    .map(|&i| {
                        let (x, y) = self.located[i].centre_px;
                        ((x - mx).powi(2) + (y - my).powi(2)).sqrt()
                    })
                    .collect()
            } else {
                raw
            };
            let finite: Vec<f64> = raw.iter().copied().filter(|v| v.is_finite()).collect();
            let lo = finite.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = finite.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let span = (hi - lo).max(1e-9);
            for (t, v) in total.iter_mut().zip(&raw) {
                *t += if v.is_finite() { (v - lo) / span } else { 1.0 };
            }
        }
        cand.iter().copied().zip(total).collect()
    }

    /// Lower is better.
    fn sup_value(&self, i: usize, s: Sup) -> f64 {
        let o = &self.located[i];
        let b = o.bbox;
        let (w, h) = o
            .size_m
            .unwrap_or((b.width() as f64 * 1e-3, b.height() as f64 * 1e-3));
        match s {
            Sup::Largest => -(w * h),
            Sup::Smallest => w * h,
            Sup::Longest => -w.max(h),
            Sup::Shortest => o.height_m.unwrap_or(w.max(h)),
            Sup::Tallest => -o.height_m.unwrap_or(h),
            Sup::Widest => -w.min(h),
            Sup::Thinnest => w.min(h),
        }
    }

    fn visible(&self) -> String {
        let labels: Vec<String> = self
            .scene
            .meta
            .objects
            .iter()
            .map(|o| format!("the {}", o.label))
            .collect();
        join_and(&labels)
    }

    fn erroneous(&self, what: &str, why: &str) -> Verdict {
        let what = what.trim();
        let article = if what.starts_with("anything")
            || what.starts_with("something")
            || what.starts_with("what ")
            || what.starts_with("the ")
        {
            ""
        } else if what.starts_with(['a', 'e', 'i', 'o', 'u']) {
            "an "
        } else {
            "a "
        };
        let seen = if self.scene.meta.objects.is_empty() {
            "no labelled objects".to_string()
        } else {
            self.visible()
        };
        let reply = format!(
            "[offline] I cannot find {article}{what} in this scene. I can see {seen}. Please check the request."
        );
        Verdict {
            kind: VerdictKind::Erroneous,
            target: Some(what.to_string()),
            box_px: None,
            candidates: Vec::new(),
            reply,
            note: Some(if why.is_empty() {
                "offline keyword grounder: no labelled object matches".into()
            } else {
                format!("offline keyword grounder: {why}")
            }),
        }
    }

    fn grasp(&self, i: usize, notes: Vec<String>) -> Verdict {
        let b = self.bbox(i);
        let label = self.label(i).to_string();
        let mut reply = format!(
            "[offline] Grasping the {label} ({}).",
            self.where_in_image(i)
        );
        if let Some(pos) = &self.located[i].position_m {
            reply.push_str(&format!(
                " It is at ({:.2}, {:.2}, {:.2}) m in the {} frame.",
                pos.x, pos.y, pos.z, self.located[i].frame
            ));
        }
        let mut notes = notes;
        notes.dedup();
        Verdict {
            kind: VerdictKind::Grasp,
            target: Some(label),
            box_px: Some(b),
            candidates: vec![b],
            reply,
            note: Some(if notes.is_empty() {
                "offline keyword grounder".into()
            } else {
                format!("offline keyword grounder: {}", notes.join("; "))
            }),
        }
    }

    fn where_in_image(&self, i: usize) -> String {
        let c = self.scene.camera();
        let (x, y) = self.located[i].centre_px;
        let h = match (3.0 * x / c.width as f64) as u32 {
            0 => "left",
            1 => "centre",
            _ => "right",
        };
        let v = match (3.0 * y / c.height as f64) as u32 {
            0 => "top",
            1 => "middle",
            _ => "bottom",
        };
        match (v, h) {
            ("middle", "centre") => "in the centre of the image".into(),
            ("middle", h) => format!("on the {h} of the image"),
            (v, "centre") => format!("at the {v} of the image"),
            (v, h) => format!("at the {v} {h} of the image"),
        }
    }

    fn clarify(&self, cand: &[usize], asked: Option<String>, notes: Vec<String>) -> Verdict {
        let xs: Vec<f64> = cand.iter().map(|&i| self.located[i].centre_px.0).collect();
        let ys: Vec<f64> = cand.iter().map(|&i| self.located[i].centre_px.1).collect();
        let spread = |v: &[f64]| {
            v.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
                - v.iter().cloned().fold(f64::INFINITY, f64::min)
        };
        let by_x = spread(&xs) >= spread(&ys);
        let mut order: Vec<usize> = cand.to_vec();
        order.sort_by(|&a, &b| {
            let (pa, pb) = (self.located[a].centre_px, self.located[b].centre_px);
            if by_x {
                pa.0.total_cmp(&pb.0)
            } else {
                pa.1.total_cmp(&pb.1)
            }
        });
        let n = order.len();
        let (first, last, axis) = if by_x {
            ("left", "right", "from the left")
        } else {
            ("top", "bottom", "from the top")
        };
        let place = |k: usize| -> String {
            let at = if by_x { "on the" } else { "at the" };
            match (n, k) {
                (2, 0) | (3, 0) => format!("{at} {first}"),
                (2, 1) | (3, 2) => format!("{at} {last}"),
                (3, 1) => "in the middle".into(),
                (_, 0) => format!("{at} far {first}"),
                (_, k) if k == n - 1 => format!("{at} far {last}"),
                (_, k) => format!("{} {axis}", ordinal_word(k + 1)),
            }
        };
        let items: Vec<String> = order
            .iter()
            .enumerate()
            .map(|(k, &i)| format!("the {} {}", self.label(i), place(k)))
            .collect();
        let reply = format!("[offline] Which one do you mean: {}?", join_or(&items));
        Verdict {
            kind: VerdictKind::Clarify,
            target: asked,
            box_px: None,
            candidates: order.iter().map(|&i| self.bbox(i)).collect(),
            reply,
            note: Some(if notes.is_empty() {
                format!("offline keyword grounder: {n} objects fit equally")
            } else {
                format!(
                    "offline keyword grounder: {n} objects fit equally; {}",
                    notes.join("; ")
                )
            }),
        }
    }
}

/// The candidates whose value is within `tol` of the lowest.
fn pick_min(values: &[(usize, f64)], tol: f64) -> Vec<usize> {
    let lo = values.iter().map(|x| x.1).fold(f64::INFINITY, f64::min);
    values
        .iter()
        .filter(|(_, v)| *v <= lo + tol)
        .map(|(i, _)| *i)
        .collect()
}

fn rel_words(k: RelKind) -> &'static str {
    match k {
        RelKind::LeftOf => "left of",
        RelKind::RightOf => "right of",
        RelKind::Above => "above",
        RelKind::Below => "below",
        RelKind::Behind => "behind",
        RelKind::InFrontOf => "in front of",
        RelKind::Near => "next to",
        RelKind::Between => "between",
    }
}

fn dirs_words(d: &[Dir]) -> String {
    d.iter()
        .map(|d| match d {
            Dir::Left => "left",
            Dir::Right => "right",
            Dir::Top => "top",
            Dir::Bottom => "bottom",
            Dir::Center => "centre",
            Dir::Front => "front",
            Dir::Back => "back",
            Dir::Nearest => "nearest",
            Dir::Farthest => "farthest",
        })
        .collect::<Vec<_>>()
        .join(" ")
}

fn sup_word(s: Sup) -> &'static str {
    match s {
        Sup::Largest => "largest",
        Sup::Smallest => "smallest",
        Sup::Longest => "longest",
        Sup::Shortest => "shortest",
        Sup::Tallest => "tallest",
        Sup::Widest => "widest",
        Sup::Thinnest => "thinnest",
    }
}

fn ordinal_word(k: usize) -> String {
    match k {
        1 => "first".into(),
        2 => "second".into(),
        3 => "third".into(),
        4 => "fourth".into(),
        5 => "fifth".into(),
        k => format!("{k}th"),
    }
}

fn join_with(items: &[String], word: &str) -> String {
    match items {
        [] => String::new(),
        [a] => a.clone(),
        [rest @ .., last] => format!("{} {word} {last}", rest.join(", ")),
    }
}

fn join_and(items: &[String]) -> String {
    join_with(items, "and")
}

fn join_or(items: &[String]) -> String {
    join_with(items, "or")
}

/// Keeps the candidates that match every group (in order), adding 2 x the match
/// strength to their scores.
fn keep_matching(
    mut cand: Vec<usize>,
    mut score: Vec<f64>,
    groups: &[Vec<String>],
    matches: impl Fn(usize, &[String]) -> Option<u8>,
) -> (Vec<usize>, Vec<f64>) {
    for group in groups {
        let mut next = Vec::new();
        let mut next_score = Vec::new();
        for (k, &i) in cand.iter().enumerate() {
            if let Some(s) = matches(i, group) {
                next.push(i);
                next_score.push(score[k] + 2.0 * s as f64);
            }
        }
        cand = next;
        score = next_score;
    }
    (cand, score)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stems_fold_both_sides_alike() {
        assert_eq!(stem("pills"), stem("pill"));
        assert_eq!(stem("bathing"), stem("bath"));
        assert_eq!(stem("boxes"), stem("box"));
        assert_eq!(stem("capped"), "cap");
        assert_eq!(stem("scissors"), "scissors");
        assert_eq!(stem("batteries"), "battery");
        assert_eq!(stem("red"), "red");
    }

    #[test]
    fn can_as_verb_is_not_a_can() {
        let t = tokenize("something that can hold water");
        assert!(t.iter().any(|t| t.raw == "can!"));
        let t = tokenize("grab the can");
        assert!(t.iter().any(|t| t.raw == "can"));
    }
}
