#!/bin/bash
# full suite; needs root (creates/deletes netns tb-a, tb-b). usage: run-suite.sh TAG
set -u
tag=$1; out=results/$tag.txt; log=results/$tag.log
rm -f $log
B=./target/release/tunnel-bench
{
echo "# suite $tag $(date -u +%FT%TZ) load: $(cat /proc/loadavg)"
echo "## A: apps poll their subscriber every 20 us (no reliance on notifications)"
TB_WAIT=poll TB_POLL_US=20 $B run --count 2000 --warmup 200 --sizes 556,56100 --modes local,zenoh,reactive,tuned,poll1,poll100 --log $log
echo "# load $(cat /proc/loadavg)"
echo "## B: apps block on their listener (event wake), look anyway after 50 ms"
TB_FALLBACK_MS=50 $B run --count 2000 --warmup 200 --sizes 556,56100 --modes local,reactive,tuned --log $log
echo "# load $(cat /proc/loadavg)"
echo "## C: discovery of a service created on side a only; bursts (primer first, then N back to back)"
$B run --count 1 --sizes 556 --modes local --discovery reactive,rpoll100,poll100,tuned --burst reactive:1000:556,tuned:1000:556,poll100:1000:556,poll1:1000:556,tuned:200:56100 --log $log
echo "# load $(cat /proc/loadavg)"
echo "## D: 200 extra services held on each side (discover() cost), apps poll 20 us"
TB_WAIT=poll TB_POLL_US=20 $B run --count 500 --warmup 50 --sizes 556 --modes reactive,tuned --hold 200 --log $log
echo "# end $(date -u +%FT%TZ) load: $(cat /proc/loadavg)"
} 2>&1 | tee $out
