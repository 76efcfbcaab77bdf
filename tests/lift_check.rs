//! "Did it work?" on before/after frame pairs rendered by the crate's ray caster: the
//! red box of `synth-table-three` held 15 cm up in the gripper, or taken away, has left
//! the table; the same frame again, or the box pushed 1 cm aside, is still on the
//! table. The verdict goes to the recording (`lift_check/`, both frames' depth, the box,
//! the words) as it does from the terminal.

mod common {
    pub mod rrd;
}
use common::rrd;

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use nalgebra::{Isometry3, Vector3};
use qwengrasp::scene::synth::{SynthSpec, presets, render};
use qwengrasp::scene::{Scene, write_scene};
use qwengrasp::session::lift_check::{NotChecked, check_lift};
use qwengrasp::viz::{LiftCheckLog, RerunSink, Viz};

fn three() -> SynthSpec {
    presets()
        .into_iter()
        .find(|s| s.name == "synth-table-three")
        .unwrap()
}

fn write(spec: &SynthSpec, dir: &Path) -> Scene {
    let r = render(spec);
    let out = dir.join(&spec.name);
    write_scene(&out, &r.meta, &r.color, &r.depth_raw, Some(&r.mask)).unwrap();
    Scene::load(&out).unwrap()
}

/// The spec with the red box moved by `by` (base frame), or taken away.
fn moved(name: &str, by: Option<Vector3<f64>>) -> SynthSpec {
    let mut s = three();
    s.name = name.into();
    let i = s.objects.iter().position(|o| o.label == "red box").unwrap();
    match by {
        Some(v) => {
            s.objects[i].pose_base = Isometry3::translation(v.x, v.y, v.z) * s.objects[i].pose_base
        }
        None => {
            s.objects.remove(i);
        }
    }
    s
}

#[test]
fn lifted_and_still_on_the_table() {
    let dir = tempfile::tempdir().unwrap();
    let before = write(&three(), dir.path());
    let bbox = before
        .meta
        .objects
        .iter()
        .find(|o| o.label == "red box")
        .unwrap()
        .bbox;
    let cases = [
        (
            "held 15 cm up",
            moved("held", Some(Vector3::new(0.0, 0.0, 0.15))),
            true,
        ),
        ("taken away", moved("gone", None), true),
        (
            "the same frame",
            moved("same", Some(Vector3::zeros())),
            false,
        ),
        (
            "pushed 1 cm aside",
            moved("pushed", Some(Vector3::new(0.0, 0.01, 0.0))),
            false,
        ),
    ];
    for (what, spec, lifted) in cases {
        let after = write(&spec, dir.path());
        let c = check_lift(&before, &after, &bbox).unwrap();
        eprintln!(
            "{what}: {} of {} points left; {}",
            c.after_points,
            c.before_points,
            c.say("red box")
        );
        assert_eq!(c.lifted, lifted, "{what}: {c:?}");
        assert!(c.before_points > 500, "{c:?}");
        // The box is 6 cm tall on a table at base z = 0.
        assert!(c.table_z_m.abs() < 0.003, "{c:?}");
        assert!((c.top_z_m - 0.06).abs() < 0.01, "{c:?}");
        let said = c.say("red box");
        assert!(
            said.contains(if lifted {
                "left the table"
            } else {
                "STILL ON THE TABLE"
            }),
            "{said}"
        );
    }
    // Without camera_to_base it cannot tell, and says so.
    let mut blind = before.clone();
    blind.t_base_cam = None;
    let e = check_lift(&blind, &before, &bbox).unwrap_err();
    assert_eq!(e, NotChecked::NoCameraToBase);
    assert!(e.to_string().starts_with("not checked"), "{e}");

    // The recording: both frames' depth and box, and the verdict.
    let path = dir.path().join("lift.rrd");
    let viz = Viz::open(&RerunSink::Save(path.clone()), || unreachable!()).unwrap();
    let after = Arc::new(write(
        &moved("held2", Some(Vector3::new(0.0, 0.0, 0.15))),
        dir.path(),
    ));
    let c = check_lift(&before, &after, &bbox).unwrap();
    viz.lift_check(
        3,
        LiftCheckLog {
            before: Arc::new(before.clone()),
            after,
            bbox,
            verdict: c.say("red box"),
            lifted: Some(c.lifted),
        },
    );
    assert!(viz.close(Duration::from_secs(5)));
    let log = rrd::read(&path);
    for e in [
        "lift_check/before/depth",
        "lift_check/after/depth",
        "lift_check/before/target",
        "lift_check/after/target",
    ] {
        assert!(log.entities.contains(e), "{e} not in {:?}", log.entities);
    }
    let verdict = rrd::texts(&log, "lift_check/verdict");
    assert_eq!(verdict.len(), 1);
    assert_eq!(verdict[0].0, 3, "on the motion's turn");
    assert!(verdict[0].1.contains("left the table"), "{verdict:?}");
    assert!(
        rrd::texts(&log, "chat")
            .iter()
            .any(|(_, t)| t.contains("left the table"))
    );
}
