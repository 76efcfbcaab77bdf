//! Chat numbers and score colours.

use super::*;

#[test]
fn chat_numbers_are_short() {
    let v = serde_json::json!([0.48102795736935355, -0.0000001, 2, "a", 0.5]);
    assert_eq!(compact(&v), "[0.481, 0, 2, a, 0.5]");
}

#[test]
fn scores_go_red_to_green() {
    let c = |s| score_colour(s).to_array();
    assert_eq!(c(0.0)[..2], [255, 0]);
    assert_eq!(c(1.0)[..2], [0, 255]);
    assert_eq!(c(0.5)[..2], [255, 255]);
}
