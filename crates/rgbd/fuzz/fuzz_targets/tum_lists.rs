//! TUM lists: `rgb.txt` / `depth.txt` (`parse_tum_list`) and `associations.txt`
//! (`parse_associations`), plus `associate` on the timestamps read. None may panic;
//! accepted rows must have finite timestamps and file names without whitespace, and rows
//! written back as `timestamp file` (or the four association columns) must read back the
//! same. `associate` must pair each row at most once, within its tolerance.

#![no_main]

use std::path::Path;

use anchorreg_rgbd::loaders::text::parse_tum_list;
use anchorreg_rgbd::loaders::tum::{associate, parse_associations};
use libfuzzer_sys::fuzz_target;

fn plain_file(name: &str) -> bool {
    !name.is_empty() && !name.chars().any(char::is_whitespace)
}

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let path = Path::new("fuzz-rgb.txt");

    if let Ok(rows) = parse_tum_list(&text, path) {
        assert!(
            rows.iter()
                .all(|r| r.timestamp.is_finite() && plain_file(&r.file) && r.line >= 1)
        );
        let written: String = rows
            .iter()
            .map(|r| format!("{} {}\n", r.timestamp, r.file))
            .collect();
        let back = parse_tum_list(&written, path)
            .unwrap_or_else(|e| panic!("written list does not read back: {e}\n{written}"));
        assert_eq!(back.len(), rows.len());
        for (a, b) in rows.iter().zip(&back) {
            assert_eq!((a.timestamp, &a.file), (b.timestamp, &b.file));
        }

        // Associate the list with itself shifted half a row: each index at most once.
        let times: Vec<f64> = rows.iter().map(|r| r.timestamp).collect();
        let max_difference = 0.02;
        let pairs = associate(&times, &times, 0.01, max_difference);
        let mut used_i = vec![false; times.len()];
        let mut used_j = vec![false; times.len()];
        for &(i, j) in &pairs {
            assert!(!used_i[i] && !used_j[j], "index paired twice");
            used_i[i] = true;
            used_j[j] = true;
            assert!((times[i] - (times[j] + 0.01)).abs() < max_difference);
        }
    }

    if let Ok(rows) = parse_associations(&text, path) {
        let written: String = rows
            .iter()
            .map(|r| {
                assert!(r.rgb_timestamp.is_finite() && r.depth_timestamp.is_finite());
                assert!(plain_file(&r.rgb_file) && plain_file(&r.depth_file));
                format!(
                    "{} {} {} {}\n",
                    r.rgb_timestamp, r.rgb_file, r.depth_timestamp, r.depth_file
                )
            })
            .collect();
        let back = parse_associations(&written, path)
            .unwrap_or_else(|e| panic!("written associations do not read back: {e}\n{written}"));
        assert_eq!(back.len(), rows.len());
        for (a, b) in rows.iter().zip(&back) {
            assert_eq!(
                (a.rgb_timestamp, &a.rgb_file, a.depth_timestamp, &a.depth_file),
                (b.rgb_timestamp, &b.rgb_file, b.depth_timestamp, &b.depth_file)
            );
        }
    }
});
