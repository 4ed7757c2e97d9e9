//! Samplers on a known sequence, the real SUN3D fragment (reads `data/samples/`,
//! sun3d-office-fragment, frames 003160..003209).

use anchorreg_rgbd::RgbdError;
use anchorreg_rgbd::loaders::threedmatch;
use anchorreg_rgbd::sampling::{
    ClipSampler, read_pair_list, resolve_pair_list, sliding_pairs, urr_test_pairs,
};

use crate::common;

#[test]
fn urr_pairs_are_every_gap_th_frame_paired_consecutively() {
    let seq = threedmatch::open(&common::sun3d_dir()).unwrap();
    let ids = |pairs: Vec<(usize, usize)>| -> Vec<(u64, u64)> {
        pairs
            .into_iter()
            .map(|(i, j)| (seq.entries()[i].frame_id, seq.entries()[j].frame_id))
            .collect()
    };
    // frames[::20] of 50 frames = 0, 20, 40.
    assert_eq!(
        urr_test_pairs(seq.len(), 20).unwrap(),
        vec![(0, 20), (20, 40)]
    );
    assert_eq!(
        ids(urr_test_pairs(seq.len(), 20).unwrap()),
        vec![(3160, 3180), (3180, 3200)]
    );
    // frames[::10] = 0, 10, 20, 30, 40.
    assert_eq!(
        urr_test_pairs(seq.len(), 10).unwrap(),
        vec![(0, 10), (10, 20), (20, 30), (30, 40)]
    );
    // gap 1 pairs every neighbour; a gap past the end leaves a single frame, no pair.
    assert_eq!(urr_test_pairs(seq.len(), 1).unwrap().len(), 49);
    assert!(urr_test_pairs(seq.len(), 50).unwrap().is_empty());
    assert_eq!(urr_test_pairs(seq.len(), 49).unwrap(), vec![(0, 49)]);
    assert!(urr_test_pairs(seq.len(), 0).is_err());
    // Every pair loads and has a ground truth.
    let (i, j) = urr_test_pairs(seq.len(), 20).unwrap()[1];
    assert!(seq.load_pair(i, j).unwrap().ground_truth().is_some());
}

#[test]
fn sliding_pairs_on_the_sequence() {
    let pairs = sliding_pairs(50, 20).unwrap();
    assert_eq!(pairs.len(), 30);
    assert_eq!(pairs[0], (0, 20));
    assert_eq!(pairs[29], (29, 49));
}

#[test]
fn clips_fit_the_sequence_and_load() {
    let seq = threedmatch::open(&common::sun3d_dir()).unwrap();
    // 6 views 20 apart need 101 frames: none in this fragment.
    assert!(ClipSampler::paper().clips(seq.len()).unwrap().is_empty());
    let s = ClipSampler {
        views: 3,
        gap: 20,
        start_stride: 5,
    };
    let clips = s.clips(seq.len()).unwrap();
    assert_eq!(clips, vec![vec![0, 20, 40], vec![5, 25, 45]]);
    let drawn = s.sample(&[seq.len()], 4, 11).unwrap();
    assert_eq!(drawn, s.sample(&[seq.len()], 4, 11).unwrap());
    let clip = seq.load_clip(&drawn[0].frames).unwrap();
    assert_eq!(clip.frames.len(), 3);
}

#[test]
fn pair_list_file_resolves_to_positions() {
    let seq = threedmatch::open(&common::sun3d_dir()).unwrap();
    let dir = common::temp_dir("pairs");
    let list = dir.join("pairs.txt");
    std::fs::write(
        &list,
        "# scene id_i id_j\nsun3d-office-fragment 3160 3175\nother-scene 1 2\nsun3d-office-fragment 3209 3190\n",
    )
    .unwrap();
    let entries = read_pair_list(&list).unwrap();
    assert_eq!(entries.len(), 3);
    assert_eq!(
        resolve_pair_list(&entries, &seq, &list).unwrap(),
        vec![(0, 15), (49, 30)]
    );

    std::fs::write(&list, "sun3d-office-fragment 3160 4000\n").unwrap();
    let entries = read_pair_list(&list).unwrap();
    let err = resolve_pair_list(&entries, &seq, &list).unwrap_err();
    assert!(matches!(err, RgbdError::Parse { line: 1, .. }), "{err}");
    assert!(matches!(
        read_pair_list(&dir.join("none.txt")),
        Err(RgbdError::Io { .. })
    ));
    std::fs::remove_dir_all(dir).ok();
}
