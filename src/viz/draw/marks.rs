//! The marks of a frame without labels in the log: `world/camera/image/marks`.

use super::Logger;
use crate::objects::FoundObjects;

impl Logger {
    /// The marks of a frame without labels: one segmentation image (class id = mark
    /// number, each mark's cells filled at full resolution) and the boxes labelled
    /// "3 red round".
    pub(in crate::viz) fn marks(&mut self, found: &FoundObjects) {
        self.set_time();
        let (Some(w), Some(h)) = (self.image_size.map(|s| s.0), self.image_size.map(|s| s.1))
        else {
            return;
        };
        let mut ids = vec![0u8; (w * h) as usize];
        let stride = found.stride_px.max(1);
        for o in &found.objects {
            let id = o.mark.min(255) as u8;
            for &(u, v) in &o.pixels {
                for y in v..(v + stride).min(h) {
                    for x in u..(u + stride).min(w) {
                        ids[(y * w + x) as usize] = id;
                    }
                }
            }
        }
        let format = rerun::datatypes::ImageFormat::segmentation(
            [w, h],
            rerun::datatypes::ChannelDatatype::U8,
        );
        self.log(
            "world/camera/image/marks",
            &rerun::SegmentationImage::new(ids, format).with_opacity(0.4),
        );
        let objs = &found.objects;
        self.log(
            "world/camera/image/marks/boxes",
            &rerun::Boxes2D::from_mins_and_sizes(
                objs.iter()
                    .map(|o| [o.box_px.x1 as f32, o.box_px.y1 as f32]),
                objs.iter()
                    .map(|o| [o.box_px.width() as f32, o.box_px.height() as f32]),
            )
            .with_labels(
                objs.iter()
                    .map(|o| format!("{} {} {}", o.mark, o.colour, o.shape.word())),
            )
            .with_class_ids(objs.iter().map(|o| o.mark.min(u16::MAX as usize) as u16)),
        );
    }
}
