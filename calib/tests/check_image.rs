//! The `calib check` picture: events land at their rectified positions in both halves, lines
//! are drawn, and the PNG decodes back.

use std::path::Path;

use calib::{LINE_RGB, StereoMaps, line_spacing, render_check_image};
use events::{Event, Polarity};

#[test]
fn events_and_epipolar_lines_are_drawn() {
    let rig =
        calib::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/calib/esvo2/rpg"))
            .unwrap();
    let maps = StereoMaps::new(&rig);
    let (w, h) = rig.rectified_size();
    let left = vec![Event::new(0, 120, 90, Polarity::On)];
    let right = vec![
        Event::new(1, 100, 60, Polarity::Off),
        Event::new(2, 100, 60, Polarity::Off),
    ];
    let img = render_check_image(&left, &right, &rig, &maps);
    assert_eq!((img.width, img.height), (2 * w + 4, h));
    let (lx, ly) = maps.left.rectify(120, 90).unwrap();
    let px = img.get(lx.round() as u32, ly.round() as u32);
    assert!(px[0] > px[2] && px[0] > 80, "left On event is red: {px:?}");
    let (rx, ry) = maps.right.rectify(100, 60).unwrap();
    let px = img.get(w + 4 + rx.round() as u32, ry.round() as u32);
    assert!(
        px[2] > px[0] && px[2] > 80,
        "right Off event is blue: {px:?}"
    );
    let line_y = line_spacing(h) / 2;
    assert_eq!(img.get(3, line_y), LINE_RGB);
    assert_eq!(img.get(w + 4 + 3, line_y), LINE_RGB);
    assert_eq!(img.get(3, line_y + 1), [0, 0, 0]);
    let mut png = Vec::new();
    img.write_png_to(&mut png).unwrap();
    let dec = png::Decoder::new(std::io::Cursor::new(png));
    let reader = dec.read_info().unwrap();
    assert_eq!(
        (reader.info().width, reader.info().height),
        (img.width, img.height)
    );
}
