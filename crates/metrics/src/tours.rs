//! Tours between waypoints (thesis 6.2): completed tours from the trip records.

/// The number of completed tours in `trips` (each `(agent, from_leg, to_leg)`, leg indices
/// 0 = F1, in time order) of a swarm of `agents` on a tour of `legs` legs: a tour is legs
/// 1, 2, …, K done one after the other by one agent. A trip that does not continue the
/// agent's run of legs (a leg skipped, repeated or out of order, a leg that is not followed
/// by the next one, an agent id out of range) breaks the run, and the next tour starts
/// with the agent's next leg 1; so a tour counted out of order is impossible.
pub fn count_tours(
    trips: impl IntoIterator<Item = (u32, usize, usize)>,
    agents: usize,
    legs: usize,
) -> u64 {
    if legs < 2 {
        return 0;
    }
    // legs done in order since the agent's last leg 1
    let mut run = vec![0usize; agents];
    let mut tours = 0;
    for (agent, from, to) in trips {
        let Some(r) = run.get_mut(agent as usize) else {
            continue;
        };
        let follows = to == (from + 1) % legs;
        *r = match (follows, from) {
            (false, _) => 0,
            (true, 0) => 1,
            (true, f) if f == *r => f + 1,
            (true, _) => 0,
        };
        if *r == legs {
            tours += 1;
            *r = 0;
        }
    }
    tours
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tours_are_counted_only_for_legs_done_in_order_by_one_agent() {
        // agent 0: 1, 2, 3 → one tour; then 1, 2, 3 again → two
        let ok = [
            (0, 0, 1),
            (0, 1, 2),
            (0, 2, 0),
            (0, 0, 1),
            (0, 1, 2),
            (0, 2, 0),
        ];
        assert_eq!(count_tours(ok, 1, 3), 2);
        // legs spread over two agents make no tour
        assert_eq!(count_tours([(0, 0, 1), (1, 1, 2), (0, 2, 0)], 2, 3), 0);
        // a skipped leg (1, 3), a repeated leg (1, 1, 2, 3 counts once: the second 1
        // restarts), a tour not starting with leg 1
        assert_eq!(count_tours([(0, 0, 1), (0, 2, 0)], 1, 3), 0);
        assert_eq!(
            count_tours([(0, 0, 1), (0, 0, 1), (0, 1, 2), (0, 2, 0)], 1, 3),
            1
        );
        assert_eq!(count_tours([(0, 1, 2), (0, 2, 0)], 1, 3), 0);
        // a trip whose end is not the next leg breaks the run
        assert_eq!(count_tours([(0, 0, 1), (0, 1, 0), (0, 2, 0)], 1, 3), 0);
        // two regions: F1→F2 then F2→F1 is a tour (a round trip)
        assert_eq!(count_tours([(0, 0, 1), (0, 1, 0), (5, 0, 1)], 1, 2), 1);
    }
}
