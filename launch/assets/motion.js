// The animation of motion.html. The page holds the drawing at t = 0 (every element
// written by launch) and DATA: per answer, its frames' times and, in pixels, every arm's
// elbow and end effector then the load. This script only moves those elements.
// `motion.html#play` presses the play button on load.
'use strict';
(function () {
  const svg = document.getElementById('motion');
  const slider = document.getElementById('slider');
  const clock = document.getElementById('time');
  const speed = document.getElementById('speed');
  const groups = svg.querySelectorAll('g.answer');
  const answers = DATA.answers.map(function (a, i) {
    const arms = Array.from(groups[i].querySelectorAll('g.arm')).map(function (g) {
      return {
        links: g.querySelector('.links'),
        spring: g.querySelector('.spring'),
        elbow: g.querySelector('.elbow'),
        hand: g.querySelector('.hand'),
      };
    });
    return { data: a, arms: arms, load: groups[i].querySelector('.load') };
  });
  const frames = Math.max.apply(null, DATA.answers.map(function (a) { return a.frames.length; }));
  const TICK_MS = 40;
  let t = 0;
  let timer = null;
  slider.max = String(frames - 1);

  // The last frame of `times` at or before `time`.
  function frameAt(times, time) {
    let lo = 0;
    let hi = times.length - 1;
    while (lo < hi) {
      const mid = (lo + hi + 1) >> 1;
      if (times[mid] <= time + 1e-9) lo = mid; else hi = mid - 1;
    }
    return lo;
  }

  function show(time) {
    t = Math.min(Math.max(time, 0), DATA.duration);
    const index = DATA.duration > 0 ? Math.round(t / DATA.duration * (frames - 1)) : 0;
    for (const a of answers) {
      const f = a.data.frames[frameAt(a.data.times, t)];
      const n = a.arms.length;
      const lx = f[4 * n];
      const ly = f[4 * n + 1];
      a.arms.forEach(function (arm, k) {
        const b = a.data.bases[k];
        const ex = f[4 * k], ey = f[4 * k + 1], hx = f[4 * k + 2], hy = f[4 * k + 3];
        arm.links.setAttribute('points', b[0] + ',' + b[1] + ' ' + ex + ',' + ey + ' ' + hx + ',' + hy);
        arm.spring.setAttribute('x1', hx);
        arm.spring.setAttribute('y1', hy);
        arm.spring.setAttribute('x2', lx);
        arm.spring.setAttribute('y2', ly);
        arm.elbow.setAttribute('cx', ex);
        arm.elbow.setAttribute('cy', ey);
        arm.hand.setAttribute('cx', hx);
        arm.hand.setAttribute('cy', hy);
      });
      a.load.setAttribute('x', lx - a.data.load / 2);
      a.load.setAttribute('y', ly - a.data.load / 2);
    }
    slider.value = String(index);
    svg.setAttribute('data-frame', String(index));
    svg.setAttribute('data-time', t.toFixed(4));
    clock.textContent = 't = ' + t.toFixed(3) + ' s';
  }

  function pause() {
    if (timer !== null) {
      clearInterval(timer);
      timer = null;
    }
    svg.setAttribute('data-playing', 'false');
  }

  // Each tick moves the time on by the tick times the speed (not by the wall clock, so a
  // busy machine slows the motion down rather than skipping it).
  function tick() {
    const next = t + TICK_MS / 1000 * Number(speed.value);
    show(next);
    if (next >= DATA.duration) pause();
  }

  function play() {
    if (t >= DATA.duration) show(0);
    if (timer === null) timer = setInterval(tick, TICK_MS);
    svg.setAttribute('data-playing', 'true');
  }

  document.getElementById('play').addEventListener('click', play);
  document.getElementById('pause').addEventListener('click', pause);
  slider.addEventListener('input', function () {
    show(frames > 1 ? Number(slider.value) / (frames - 1) * DATA.duration : 0);
  });
  show(0);
  if (location.hash === '#play') document.getElementById('play').click();
})();
