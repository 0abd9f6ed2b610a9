//! Envelope and codec: round trips and every documented rejection.
#![allow(clippy::unwrap_used)] // helpers outside #[test] fns

use proptest::prelude::*;
use protocol::*;

fn robot() -> RobotId {
    RobotId::new("drone-1").unwrap()
}

fn pose() -> PoseWithCovariance {
    let mut pose = PoseWithCovariance::identity_with_diagonal([0.01, 0.01, 0.02, 1e-4, 1e-4, 1e-3]);
    let half = 0.3_f64;
    pose.rotation = [half.cos(), 0.0, 0.0, half.sin()];
    pose.translation_m = [1.0, -2.0, 3.5];
    pose
}

fn depth(points: Vec<[f32; 3]>) -> DepthBatch {
    DepthBatch {
        robot: robot(),
        seq: Seq(42),
        stamp_secs: 12.25,
        map_from_sensor: pose(),
        noise: NoiseParams {
            along: [0.001, 0.002, 0.003],
            lateral: [0.001, 0.0, 0.001],
        },
        max_height_m: Some(1.5),
        points_in_sensor: points,
        flight_complete: false,
        anchor: None,
    }
}

fn geometry() -> GridGeometryWire {
    GridGeometryWire {
        resolution_m: 0.04,
        origin_m: [-1.0, 2.0],
        cols: 100,
        rows: 50,
    }
}

fn cells(indices: impl IntoIterator<Item = u32>) -> Vec<CellWire> {
    indices
        .into_iter()
        .map(|index| CellWire {
            index,
            height_m: index as f32 * 0.01,
            variance_m2: 0.002,
        })
        .collect()
}

fn patch(cells: Vec<CellWire>) -> TerrainPatch {
    TerrainPatch {
        robot: RobotId::new("walker").unwrap(),
        seq: Seq(3),
        stamp_secs: 1.0,
        geometry: geometry(),
        cells,
    }
}

/// Builds an envelope by hand from the documented layout.
fn forge(version: u16, kind: u8, flags: u8, payload: &[u8]) -> Vec<u8> {
    let mut out = MAGIC.to_vec();
    out.extend_from_slice(&version.to_le_bytes());
    out.push(kind);
    out.push(flags);
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(payload);
    out
}

fn forge_message<T: serde::Serialize>(kind: MessageKind, message: &T) -> Vec<u8> {
    forge(
        PROTOCOL_VERSION,
        kind.tag(),
        0,
        &postcard::to_allocvec(message).unwrap(),
    )
}

fn round_trip<M: WireMessage + PartialEq + std::fmt::Debug>(message: &M) {
    let bytes = encode(message).unwrap();
    assert_eq!(peek_kind(&bytes).unwrap(), M::KIND.tag());
    assert_eq!(&decode::<M>(&bytes).unwrap(), message);
}

#[test]
fn every_message_round_trips() {
    round_trip(&depth(vec![[1.0, 2.0, 3.0], [-0.5, 0.0, 9.0]]));
    round_trip(&patch(cells([0, 7, 4999])));
    round_trip(&WalkerTelemetry {
        robot: robot(),
        stamp_secs: 3.0,
        pose: pose(),
        goal_reached: true,
    });
    round_trip(&MapBatch {
        batch: BatchId(5),
        base: Some(BatchId(4)),
        stamp_secs: 8.0,
        geometry: geometry(),
        cells: cells(0..100),
        complete: true,
        landmarks: Vec::new(),
        removed_landmarks: Vec::new(),
        corrections: Vec::new(),
    });
    round_trip(&BatchAnnounce {
        latest: Some(BatchId(9)),
    });
    round_trip(&Ack {
        robot: robot(),
        stream: StreamKind::Depth,
        seq: Seq(u64::MAX),
    });
    round_trip(&Chunk {
        stream_seq: Seq(1),
        index: 1,
        count: 3,
        total_len: 10,
        bytes: vec![1, 2, 3],
    });
}

#[test]
fn large_payloads_are_compressed_and_survive() {
    let points: Vec<[f32; 3]> = (0..20_000).map(|i| [i as f32 * 0.001, 0.0, 1.0]).collect();
    let message = depth(points);
    let bytes = encode(&message).unwrap();
    let raw_len = postcard::to_allocvec(&message).unwrap().len();
    assert_eq!(bytes[7] & 1, 1, "compression flag");
    assert!(bytes.len() < raw_len, "{} vs {raw_len}", bytes.len());
    assert_eq!(decode::<DepthBatch>(&bytes).unwrap(), message);
}

#[test]
fn incompressible_payloads_are_sent_raw() {
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 * 1e-4
    };
    let message = depth((0..20_000).map(|_| [next(), next(), next()]).collect());
    let bytes = encode(&message).unwrap();
    assert_eq!(bytes[7] & 1, 0, "compression flag");
    assert_eq!(
        bytes.len(),
        HEADER_LEN + postcard::to_allocvec(&message).unwrap().len()
    );
    assert_eq!(decode::<DepthBatch>(&bytes).unwrap(), message);
}

#[test]
fn every_prefix_is_rejected() {
    let small = encode(&patch(cells([1, 2, 3]))).unwrap();
    let large = encode(&patch(cells(0..4000))).unwrap();
    assert_eq!(large[7] & 1, 1);
    for bytes in [small, large] {
        for len in 0..bytes.len() {
            assert!(
                decode::<TerrainPatch>(&bytes[..len]).is_err(),
                "prefix {len}"
            );
        }
    }
}

#[test]
fn trailing_bytes_are_rejected() {
    let mut bytes = encode(&BatchAnnounce {
        latest: Some(BatchId(1)),
    })
    .unwrap();
    bytes.push(0);
    assert!(matches!(
        decode::<BatchAnnounce>(&bytes),
        Err(DecodeError::TrailingBytes { extra: 1 })
    ));

    // Garbage inside the declared payload, after the message.
    let mut payload = postcard::to_allocvec(&BatchAnnounce {
        latest: Some(BatchId(1)),
    })
    .unwrap();
    payload.extend_from_slice(&[7, 7]);
    let forged = forge(
        PROTOCOL_VERSION,
        MessageKind::BatchAnnounce.tag(),
        0,
        &payload,
    );
    assert!(matches!(
        decode::<BatchAnnounce>(&forged),
        Err(DecodeError::TrailingBytes { extra: 2 })
    ));
}

#[test]
fn header_mismatches_are_rejected() {
    let message = BatchAnnounce {
        latest: Some(BatchId(1)),
    };
    let good = encode(&message).unwrap();

    let mut bad = good.clone();
    bad[0] = b'X';
    assert!(matches!(
        decode::<BatchAnnounce>(&bad),
        Err(DecodeError::BadMagic(_))
    ));

    let payload = postcard::to_allocvec(&message).unwrap();
    let other_version = forge(
        PROTOCOL_VERSION + 1,
        MessageKind::BatchAnnounce.tag(),
        0,
        &payload,
    );
    assert!(matches!(
        decode::<BatchAnnounce>(&other_version),
        Err(DecodeError::UnsupportedVersion { got }) if got == PROTOCOL_VERSION + 1
    ));

    assert!(matches!(
        decode::<Ack>(&good),
        Err(DecodeError::WrongKind {
            expected: MessageKind::Ack,
            got: 5
        })
    ));

    let flagged = forge(
        PROTOCOL_VERSION,
        MessageKind::BatchAnnounce.tag(),
        0b10,
        &payload,
    );
    assert!(matches!(
        decode::<BatchAnnounce>(&flagged),
        Err(DecodeError::UnknownFlags(0b10))
    ));
}

#[test]
fn oversized_payloads_are_rejected() {
    // Declared length far over the limit: refused before looking at the body.
    let mut huge = forge(PROTOCOL_VERSION, MessageKind::WalkerTelemetry.tag(), 0, &[]);
    huge[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(matches!(
        decode::<WalkerTelemetry>(&huge),
        Err(DecodeError::Oversized { .. })
    ));

    // Actual body over the per-kind limit.
    let body = vec![0u8; WalkerTelemetry::MAX_PAYLOAD_BYTES + 1];
    let forged = forge(
        PROTOCOL_VERSION,
        MessageKind::WalkerTelemetry.tag(),
        0,
        &body,
    );
    assert!(matches!(
        decode::<WalkerTelemetry>(&forged),
        Err(DecodeError::Oversized { .. })
    ));

    // Too many points is refused at the source.
    let too_many = depth(vec![[0.0; 3]; drone_to_server::MAX_DEPTH_POINTS + 1]);
    assert!(matches!(
        encode(&too_many),
        Err(EncodeError::Invalid(ValidationError::TooMany {
            field: "points_in_sensor",
            ..
        }))
    ));
}

#[test]
fn zip_bombs_are_rejected_without_inflating() {
    // A real lz4 block of 8 MiB of zeros claimed for a 1 KiB-limited kind.
    let zeros = vec![0u8; 8 << 20];
    let mut payload = (zeros.len() as u32).to_le_bytes().to_vec();
    payload.extend_from_slice(&lz4_flex::block::compress(&zeros));
    assert!(payload.len() < 64 << 10);
    let bomb = forge(
        PROTOCOL_VERSION,
        MessageKind::WalkerTelemetry.tag(),
        1,
        &payload,
    );
    assert!(matches!(
        decode::<WalkerTelemetry>(&bomb),
        Err(DecodeError::Oversized { .. })
    ));

    // Within the kind's limit but impossible for the block size: refused before allocating.
    let mut lie = (20_000_000u32).to_le_bytes().to_vec();
    lie.extend_from_slice(&[0x1f, 0, 1, 0]);
    let forged = forge(PROTOCOL_VERSION, MessageKind::TerrainPatch.tag(), 1, &lie);
    assert!(matches!(
        decode::<TerrainPatch>(&forged),
        Err(DecodeError::Decompress(_))
    ));

    // Declared length that does not match the block.
    let raw = postcard::to_allocvec(&BatchAnnounce {
        latest: Some(BatchId(3)),
    })
    .unwrap();
    let mut short = ((raw.len() + 1) as u32).to_le_bytes().to_vec();
    short.extend_from_slice(&lz4_flex::block::compress(&raw));
    let forged = forge(
        PROTOCOL_VERSION,
        MessageKind::BatchAnnounce.tag(),
        1,
        &short,
    );
    assert!(matches!(
        decode::<BatchAnnounce>(&forged),
        Err(DecodeError::Decompress(_))
    ));
}

#[test]
fn non_finite_values_are_rejected() {
    let cases: Vec<DepthBatch> = vec![
        depth(vec![[0.0, f32::NAN, 1.0]]),
        depth(vec![[f32::INFINITY, 0.0, 1.0]]),
        DepthBatch {
            stamp_secs: f64::NAN,
            ..depth(vec![])
        },
        DepthBatch {
            max_height_m: Some(f32::NEG_INFINITY),
            ..depth(vec![])
        },
        DepthBatch {
            noise: NoiseParams {
                along: [f32::NAN, 0.0, 0.0],
                lateral: [0.0; 3],
            },
            ..depth(vec![])
        },
        {
            let mut d = depth(vec![]);
            d.map_from_sensor.covariance[10] = f64::NAN;
            d
        },
        {
            let mut d = depth(vec![]);
            d.map_from_sensor.rotation = [0.9, 0.0, 0.0, 0.0];
            d
        },
    ];
    for case in cases {
        assert!(encode(&case).is_err());
        let forged = forge_message(MessageKind::DepthBatch, &case);
        assert!(
            matches!(decode::<DepthBatch>(&forged), Err(DecodeError::Invalid(_))),
            "{case:?}"
        );
    }
    let mut cell = patch(cells([1]));
    cell.cells[0].variance_m2 = f32::NAN;
    let forged = forge_message(MessageKind::TerrainPatch, &cell);
    assert!(matches!(
        decode::<TerrainPatch>(&forged),
        Err(DecodeError::Invalid(_))
    ));
}

#[test]
fn impossible_grids_and_indices_are_rejected() {
    let check = |p: &TerrainPatch| {
        let forged = forge_message(MessageKind::TerrainPatch, p);
        decode::<TerrainPatch>(&forged).err()
    };
    let out_of_range = patch(cells([0, 5000]));
    assert!(matches!(
        check(&out_of_range),
        Some(DecodeError::Invalid(ValidationError::CellIndexOutOfRange {
            index: 5000,
            cells: 5000
        }))
    ));
    let unsorted = patch(cells([3, 2]));
    assert!(matches!(
        check(&unsorted),
        Some(DecodeError::Invalid(ValidationError::CellsNotSorted { .. }))
    ));
    let duplicate = patch(cells([2, 2]));
    assert!(matches!(
        check(&duplicate),
        Some(DecodeError::Invalid(ValidationError::CellsNotSorted { .. }))
    ));
    for geometry in [
        GridGeometryWire {
            resolution_m: 0.0,
            ..geometry()
        },
        GridGeometryWire {
            resolution_m: -0.04,
            ..geometry()
        },
        GridGeometryWire {
            resolution_m: f64::NAN,
            ..geometry()
        },
        GridGeometryWire {
            origin_m: [f64::INFINITY, 0.0],
            ..geometry()
        },
        GridGeometryWire {
            cols: 0,
            ..geometry()
        },
        GridGeometryWire {
            cols: u32::MAX,
            rows: u32::MAX,
            ..geometry()
        },
    ] {
        let p = TerrainPatch {
            geometry,
            ..patch(vec![])
        };
        assert!(
            matches!(
                check(&p),
                Some(DecodeError::Invalid(ValidationError::BadGeometry(_)))
            ),
            "{geometry:?}"
        );
    }
    let backwards = MapBatch {
        batch: BatchId(3),
        base: Some(BatchId(3)),
        stamp_secs: 0.0,
        geometry: geometry(),
        cells: vec![],
        complete: false,
        landmarks: Vec::new(),
        removed_landmarks: Vec::new(),
        corrections: Vec::new(),
    };
    let forged = forge_message(MessageKind::MapBatch, &backwards);
    assert!(matches!(
        decode::<MapBatch>(&forged),
        Err(DecodeError::Invalid(ValidationError::Inconsistent(_)))
    ));
}

#[test]
fn invalid_ids_are_rejected() {
    // A robot id that serde accepts but the id rules do not.
    #[derive(serde::Serialize)]
    struct RawAck {
        robot: String,
        stream: StreamKind,
        seq: Seq,
    }
    for bad in ["", "Drone", "a/b", "server", "x*"] {
        let forged = forge_message(
            MessageKind::Ack,
            &RawAck {
                robot: bad.into(),
                stream: StreamKind::Depth,
                seq: Seq(1),
            },
        );
        assert!(
            matches!(
                decode::<Ack>(&forged),
                Err(DecodeError::Invalid(ValidationError::Id(_)))
            ),
            "{bad:?}"
        );
    }
}

fn arb_point() -> impl Strategy<Value = [f32; 3]> {
    [-100.0f32..100.0, -100.0f32..100.0, 0.0f32..50.0]
}

proptest! {
    #[test]
    fn depth_batches_round_trip(points in prop::collection::vec(arb_point(), 0..3000), seq in any::<u64>(), stamp in 0.0f64..1e6) {
        let message = DepthBatch { seq: Seq(seq), stamp_secs: stamp, ..depth(points) };
        prop_assert_eq!(decode::<DepthBatch>(&encode(&message).unwrap()).unwrap(), message);
    }

    #[test]
    fn terrain_patches_round_trip(indices in prop::collection::btree_set(0u32..5000, 0..500), h in -5.0f32..5.0) {
        let mut message = patch(cells(indices));
        for c in &mut message.cells { c.height_m += h; }
        prop_assert_eq!(decode::<TerrainPatch>(&encode(&message).unwrap()).unwrap(), message);
    }

    #[test]
    fn garbage_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..2000)) {
        let _ = decode::<DepthBatch>(&bytes);
        let _ = decode::<TerrainPatch>(&bytes);
        let _ = decode::<MapBatch>(&bytes);
        let _ = decode::<WalkerTelemetry>(&bytes);
        let _ = decode::<Ack>(&bytes);
        let _ = decode::<Chunk>(&bytes);
        let _ = peek_kind(&bytes);
    }

    #[test]
    fn garbage_behind_a_valid_header_never_panics(kind in 1u8..8, flags in 0u8..2, body in prop::collection::vec(any::<u8>(), 0..2000)) {
        let bytes = forge(PROTOCOL_VERSION, kind, flags, &body);
        let _ = decode::<DepthBatch>(&bytes);
        let _ = decode::<TerrainPatch>(&bytes);
        let _ = decode::<MapBatch>(&bytes);
        let _ = decode::<WalkerTelemetry>(&bytes);
        let _ = decode::<BatchAnnounce>(&bytes);
        let _ = decode::<Ack>(&bytes);
        let _ = decode::<Chunk>(&bytes);
    }

    /// Flipping any byte of a valid message gives either an error or a message that
    /// still passes validation.
    #[test]
    fn corrupted_messages_fail_or_stay_valid(position in any::<prop::sample::Index>(), value in any::<u8>()) {
        let mut bytes = encode(&patch(cells([0, 10, 20, 4999]))).unwrap();
        let i = position.index(bytes.len());
        bytes[i] = value;
        if let Ok(message) = decode::<TerrainPatch>(&bytes) {
            prop_assert!(message.validate().is_ok());
        }
    }
}

fn keyframe() -> Keyframe {
    Keyframe {
        robot: robot(),
        seq: Seq(7),
        index: 2,
        stamp_secs: 3.5,
        odom_from_camera: pose(),
        camera: CameraWire {
            width_px: 752,
            height_px: 480,
            projection: [257.8, 257.8, 376.0, 240.0],
            distortion: [-0.05, 0.002, 1e-4, -1e-4],
            max_radius: 1.8,
        },
        observations: (0..50)
            .map(|i| ObservationWire {
                pixel: [i as f32 * 10.0, 100.5],
                descriptor: [i, !i, i * 3, 7],
                track: i,
                inverse_depth: (i % 3 != 0).then_some(InverseDepthWire {
                    per_m: 0.3 + i as f32 * 0.01,
                    sigma_per_m: 0.018,
                }),
            })
            .collect(),
        final_keyframe: false,
    }
}

fn batch_with_landmarks() -> MapBatch {
    MapBatch {
        batch: BatchId(3),
        base: Some(BatchId(2)),
        stamp_secs: 9.0,
        geometry: geometry(),
        cells: cells([1, 5]),
        complete: false,
        landmarks: vec![LandmarkWire {
            id: 11,
            position_m: [1.0, 2.0, 0.5],
            descriptor: [1, 2, 3, 4],
            sigma_m: 0.01,
        }],
        removed_landmarks: vec![4, 9],
        corrections: vec![TrajectoryCorrection {
            robot: robot(),
            map_from_odom_xyz_m: [0.1, -0.2, 0.0],
            map_from_odom_yaw_rad: 0.05,
        }],
    }
}

#[test]
fn keyframes_and_landmark_batches_round_trip() {
    round_trip(&keyframe());
    round_trip(&batch_with_landmarks());
    let mut anchored = depth(vec![[1.0, 2.0, 3.0]]);
    anchored.anchor = Some(DepthAnchor {
        keyframe: 2,
        translation_m: [0.1, 0.0, 0.0],
        rotation: [1.0, 0.0, 0.0, 0.0],
    });
    round_trip(&anchored);
}

#[test]
fn bad_keyframes_and_landmarks_are_rejected() {
    let mut off_image = keyframe();
    off_image.observations[3].pixel = [752.0, 10.0];
    assert!(encode(&off_image).is_err());
    let mut nan_pixel = keyframe();
    nan_pixel.observations[0].pixel[1] = f32::NAN;
    assert!(encode(&nan_pixel).is_err());
    let mut bad_camera = keyframe();
    bad_camera.camera.projection[0] = -1.0;
    assert!(encode(&bad_camera).is_err());
    for (per_m, sigma_per_m) in [(-0.2, 0.01), (0.0, 0.01), (f32::NAN, 0.01), (0.3, 0.0)] {
        let mut bad_depth = keyframe();
        bad_depth.observations[1].inverse_depth = Some(InverseDepthWire { per_m, sigma_per_m });
        assert!(encode(&bad_depth).is_err(), "{per_m} ± {sigma_per_m}");
    }
    let mut nan_landmark = batch_with_landmarks();
    nan_landmark.landmarks[0].position_m[2] = f64::INFINITY;
    assert!(encode(&nan_landmark).is_err());
    let mut negative_sigma = batch_with_landmarks();
    negative_sigma.landmarks[0].sigma_m = -0.1;
    assert!(encode(&negative_sigma).is_err());
    let mut bad_anchor = depth(vec![]);
    bad_anchor.anchor = Some(DepthAnchor {
        keyframe: 1,
        translation_m: [0.0; 3],
        rotation: [0.9, 0.0, 0.0, 0.0],
    });
    assert!(encode(&bad_anchor).is_err());
    // Forged past `encode`'s own check: decode must refuse it too.
    let bytes = forge_message(MessageKind::Keyframe, &off_image);
    assert!(decode::<Keyframe>(&bytes).is_err());
}
