use super::*;

fn seg(x0: i64, y0: i64, x1: i64, y1: i64) -> Seg {
    Seg {
        from: I64Vec2::new(x0, y0),
        to: I64Vec2::new(x1, y1),
    }
}

#[test]
fn closest_approach_closed_form() {
    // Static: 9 apart collides, 10 apart does not.
    assert!(come_closer_than(&seg(0, 0, 0, 0), &seg(9, 0, 9, 0), 10));
    assert!(!come_closer_than(&seg(0, 0, 0, 0), &seg(10, 0, 10, 0), 10));
    // Head-on swap: clean end points, contact in the middle.
    assert!(come_closer_than(&seg(0, 0, 20, 0), &seg(20, 0, 0, 0), 10));
    // Moving apart from 10: closest at t = 0, no collision.
    assert!(!come_closer_than(&seg(0, 0, -5, 0), &seg(10, 0, 15, 0), 10));
    // Closing in to end exactly 10 apart.
    assert!(!come_closer_than(&seg(0, 0, 5, 0), &seg(20, 0, 15, 0), 10));
    // Diagonal pass with interior minimum sqrt(98) < 10.
    assert!(come_closer_than(&seg(4, 10, 9, 10), &seg(0, 0, 0, 5), 10));
}

#[test]
fn round_div_rounds_to_nearest() {
    assert_eq!(round_div(I64Vec2::new(7, -7), 2), I64Vec2::new(4, -3));
    assert_eq!(round_div(I64Vec2::new(10, 0), 3), I64Vec2::new(3, 0));
    assert_eq!(round_div(I64Vec2::new(0, 0), 5), I64Vec2::ZERO);
}

#[test]
fn displacement_rules() {
    let p = AgvState {
        x_cells: 15,
        y_cells: 15,
        heading: 1,
        velocity: 1,
        ..AgvState::default()
    };
    let good = AgvState {
        x_cells: 17,
        velocity: 2,
        ..p
    };
    let short = AgvState {
        x_cells: 16,
        ..good
    };
    let diag = AgvState {
        y_cells: 16,
        ..good
    };
    for (q, want) in [
        (good, None),
        (short, Some(ViolationKind::DisplacementMismatch)),
        (diag, Some(ViolationKind::OffAxisMotion)),
    ] {
        assert_eq!(displacement_error(&p, &q), want, "{q:?}");
    }
}
