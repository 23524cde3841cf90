// node tests/browser/shot.mjs REPORT.html OUT.png [--open N] [--full]
// Screenshot of a report at 1280x800; --open N opens the N-th row's details first.
import { launch } from "./launch.mjs";
import { pathToFileURL } from "node:url";
import { resolve } from "node:path";

const [html, png, ...rest] = process.argv.slice(2);
const openIdx = rest.includes("--open") ? +rest[rest.indexOf("--open") + 1] : null;
const b = await launch();
try {
  const page = await b.context.newPage();
  const errors = [];
  page.on("console", (m) => { if (m.type() === "error") errors.push(m.text()); });
  page.on("pageerror", (e) => errors.push(String(e)));
  await page.goto(pathToFileURL(resolve(html)).href);
  await page.waitForSelector("html[data-ready='1']", { timeout: 20000 });
  if (openIdx != null) {
    await page.locator("#file-table tbody tr").nth(openIdx).click();
    await page.waitForSelector("#details .plot svg", { timeout: 10000 });
  }
  await page.screenshot({ path: png, fullPage: rest.includes("--full") });
  console.log(JSON.stringify({ errors, requests: b.requests }));
} finally {
  await b.close();
}
