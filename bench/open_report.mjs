// node bench/open_report.mjs REPEATS A.html [B.html ...]
// Open-to-rendered time of each report in headless chromium (a fresh page per run):
// performance.now() (time since navigation start, so it includes reading and parsing the
// HTML and the embedded JSON) when the page's script has built the summary and the table
// ("rendered") and after the next frame, table laid out and painted ("painted"), and
// the time from a click on the row with the most problem channels to its first SVG plot.
import { pathToFileURL } from "node:url";
import { resolve } from "node:path";
import { launch } from "../tests/browser/launch.mjs";

const [repeats, ...files] = process.argv.slice(2);
const b = await launch({ width: 1280, height: 800 });
const out = {};
try {
  for (const f of files) {
    const runs = [];
    for (let i = 0; i < +repeats; i++) {
      const page = await b.context.newPage();
      const errors = [];
      page.on("pageerror", (e) => errors.push(String(e)));
      const t0 = Date.now();
      await page.goto(pathToFileURL(resolve(f)).href, { waitUntil: "commit" });
      await page.waitForSelector("html[data-painted='1']", { timeout: 60000 });
      const wall = Date.now() - t0;
      const r = await page.evaluate(() => ({ rendered: window.rotcleanReport.renderedAt,
        painted: window.rotcleanReport.paintedAt,
        script: window.rotcleanReport.renderMs, rows: document.querySelectorAll("#file-table tbody tr").length }));
      // of the rows drawn, the one whose file has the most channels with curve samples
      const idx = await page.evaluate(() => {
        const lines = document.getElementById("rotclean-samples").textContent.replace(/^\n/, "").split("\n");
        let best = -1, n = 0;
        document.querySelectorAll("#file-table tbody tr").forEach((tr) => {
          const i = +tr.dataset.index, k = lines[i] ? Object.keys(JSON.parse(lines[i])).length : 0;
          if (k > n) { n = k; best = i; }
        });
        return best;
      });
      let plotMs = null;
      if (idx >= 0) {
        const cell = page.locator(`#file-table tbody tr[data-index="${idx}"] td[data-col="path"]`);
        await cell.scrollIntoViewIfNeeded();
        const c0 = await page.evaluate(() => performance.now());
        await cell.click();
        await page.waitForSelector("#details svg.curves");
        plotMs = (await page.evaluate(() => performance.now())) - c0;
      }
      runs.push({ ...r, wall, plotMs, errors });
      await page.close();
    }
    out[f] = runs;
  }
} finally {
  await b.close();
}
console.log(JSON.stringify(out));
