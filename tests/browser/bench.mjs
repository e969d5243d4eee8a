// ms per corrective update of the one driver in the page, for the synthetic SMPL-X fixture
// (55 joints: 486 correctives, 10475 vertices) in headless Chromium; also one whole frame
// (drive + SwiftShader draw). A measurement, not a test: prints the figures for the README.
// Run: bash tests/browser/run.sh --bench
import { FX, launch, poseBySliders, startView } from './harness.mjs';

const b = await launch();
const v = await startView([FX.smplx]);
try {
  const page = await b.open(v.url);
  const info = await page.evaluate(() => window.__bodyport.state());
  await poseBySliders(page, 55, { 1: [0.4, 0.1, 0.2], 18: [0.2, -1.2, 0.1], 22: [0.3, 0, 0] });
  const drive = [];
  for (let i = 0; i < 7; i++) drive.push(await page.evaluate(() => window.__bodyport.timeDrive(500)));
  const frame = [];
  for (let i = 0; i < 5; i++) frame.push(await page.evaluate(() => window.__bodyport.timeFrame(5)));
  const median = (a) => [...a].sort((x, y) => x - y)[Math.floor(a.length / 2)];
  const chromium = await b.ctx.browser()?.version?.();
  console.log(JSON.stringify({
    model: 'synthetic SMPL-X (tests/python/fixtures.py)',
    correctives: info.correctives,
    morph_targets: info.weights.length,
    drive_ms_median: +median(drive).toFixed(4),
    drive_ms_runs: drive.map((x) => +x.toFixed(4)),
    frame_ms_median_swiftshader: +median(frame).toFixed(1),
    chromium: chromium || 'see chromium --version',
    errors: b.errors,
  }, null, 1));
} finally {
  await v.stop();
  await b.close();
}
