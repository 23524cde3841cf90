// node tests/browser/report_check.mjs PLAN.json
// Opens a generated report in headless chromium and drives it like a person (clicks, typing,
// keys); prints one JSON object with what it saw, for tests/test_htmlreport_browser.py.
// PLAN: {report, screenshot, search, code, status, sortCol, plotInput}
import { readFileSync, statSync } from "node:fs";
import { pathToFileURL } from "node:url";
import { resolve } from "node:path";
import { launch } from "./launch.mjs";

const plan = JSON.parse(readFileSync(process.argv[2], "utf8"));
const out = { errors: [], steps: {} };
const b = await launch({ width: 1280, height: 800,
  allow: plan.httpUrl ? [new URL(plan.httpUrl).origin] : [] });

async function rows(page) {
  return page.$$eval("#file-table tbody tr", (trs) => trs.map((tr) => {
    const o = {};
    tr.querySelectorAll("td").forEach((td) => { o[td.dataset.col] = td.textContent; });
    o.status_key = tr.dataset.status;
    return o;
  }));
}
async function ariaSorts(page) {
  return page.$$eval("#file-table thead th", (ths) =>
    Object.fromEntries(ths.map((th) => [th.dataset.col, th.getAttribute("aria-sort")])));
}

try {
  const page = await b.context.newPage();
  page.on("console", (m) => { if (m.type() === "error" || m.type() === "warning") out.errors.push(`${m.type()}: ${m.text()}`); });
  page.on("pageerror", (e) => out.errors.push(`pageerror: ${e}`));
  await page.goto(pathToFileURL(resolve(plan.report)).href);
  await page.waitForSelector("html[data-ready='1']", { timeout: 30000 });
  out.renderMs = await page.evaluate(() => window.rotcleanReport.renderMs);
  out.title = await page.title();
  out.summary = await page.$$eval(".card", (cs) => Object.fromEntries(cs.map((c) => [c.id, c.querySelector(".n").textContent])));
  out.options = await page.$$eval("#options td", (tds) => tds.map((t) => t.textContent));
  out.prefix = await page.evaluate(() => document.getElementById("path-prefix")?.textContent || "");
  out.steps.initial = await rows(page);
  out.columns = await page.$$eval("#file-table thead th", (ths) => ths.map((th) => th.dataset.col));

  // sorting: real clicks on the header button, twice (ascending, then descending)
  const header = page.locator(`#file-table thead th[data-col="${plan.sortCol}"] button`);
  await header.click();
  out.steps.sortAsc = await rows(page);
  out.ariaAsc = await ariaSorts(page);
  await header.click();
  out.steps.sortDesc = await rows(page);
  out.ariaDesc = await ariaSorts(page);
  // keyboard on a header: Enter sorts by it (a button)
  await page.locator('#file-table thead th[data-col="path"] button').focus();
  await page.keyboard.press("Enter");
  out.steps.sortPath = await rows(page);

  // filtering: typing in the search box, choosing in the selects
  await page.locator("#f-path").click();
  await page.keyboard.type(plan.search, { delay: 5 });
  out.steps.search = await rows(page);
  out.shownSearch = await page.locator("#shown").textContent();
  await page.locator("#f-path").fill("");
  await page.locator("#f-status").selectOption(plan.status);
  out.steps.status = await rows(page);
  await page.locator("#f-status").selectOption("");
  await page.locator("#f-code").selectOption(plan.code);
  out.steps.code = await rows(page);
  await page.locator("#f-code").selectOption("");
  out.steps.reset = await rows(page);

  // keyboard: click the first row, arrow down twice, Enter opens that row's details
  await page.locator('#file-table tbody tr td[data-col="path"]').first().click();
  await page.keyboard.press("Escape");
  await page.keyboard.press("ArrowDown");
  await page.keyboard.press("ArrowDown");
  out.focusedAfterArrows = await page.evaluate(() => document.activeElement.querySelector('td[data-col="path"]')?.textContent);
  out.focusedIsRow = await page.evaluate(() => document.activeElement.tagName);
  await page.keyboard.press("Enter");
  await page.waitForSelector("#details:not([hidden])");
  out.detailsTitleKeyboard = await page.locator("#details-title").textContent();
  await page.keyboard.press("Escape");
  out.detailsHiddenAfterEscape = await page.locator("#details").isHidden();
  out.focusAfterEscape = await page.evaluate(() => document.activeElement.querySelector('td[data-col="path"]')?.textContent);
  // Space opens too
  await page.keyboard.press(" ");
  out.detailsOpenBySpace = await page.locator("#details").isVisible();
  await page.keyboard.press("Escape");

  // a failed file shows its one-line error
  if (plan.errorInput) {
    await page.locator("#f-path").fill(plan.errorInput);
    await page.locator('#file-table tbody tr td[data-col="path"]').first().click();
    out.errorText = await page.locator("#details-error").textContent();
    await page.keyboard.press("Escape");
    await page.locator("#f-path").fill("");
  }

  // opening a row with problems draws its SVG plot (lazily: none before)
  out.svgBefore = await page.locator("#details svg.curves").count();
  const target = page.locator("#file-table tbody tr", { has: page.locator(`td[data-col="path"]`, { hasText: plan.plotInput }) }).first();
  await target.locator('td[data-col="path"]').click();
  await page.waitForSelector("#details svg.curves", { timeout: 10000 });
  out.plot = await page.$eval("#details svg.curves", (svg) => ({
    label: svg.getAttribute("aria-label"),
    before: svg.querySelectorAll("polyline.before").length,
    after: svg.querySelectorAll("polyline.after").length,
    flipMarks: svg.querySelectorAll(".mark-tri").length,
    jumpMarks: svg.querySelectorAll(".mark-diamond").length,
    width: svg.getBoundingClientRect().width, height: svg.getBoundingClientRect().height,
  }));
  out.detailsTitle = await page.locator("#details-title").textContent();
  out.channelTargets = await page.$$eval("#details .chan", (cs) => cs.map((c) => c.dataset.target));
  await page.screenshot({ path: plan.screenshot });
  out.screenshotBytes = statSync(plan.screenshot).size;

  // a big report: rows are drawn a page at a time, on scroll and on keyboard moves
  if (plan.bigReport) {
    const big = await b.context.newPage();
    big.on("pageerror", (e) => out.errors.push(`pageerror: ${e}`));
    await big.goto(pathToFileURL(resolve(plan.bigReport)).href);
    await big.waitForSelector("html[data-ready='1']");
    const count = () => big.locator("#file-table tbody tr").count();
    out.big = { initial: await count() };
    await big.locator(".table-wrap").evaluate((w) => { w.scrollTop = w.scrollHeight; });
    await big.waitForFunction((n) => document.querySelectorAll("#file-table tbody tr").length > n, out.big.initial);
    out.big.afterScroll = await count();
    await big.locator('#file-table tbody tr td[data-col="path"]').first().click();
    await big.keyboard.press("Escape");
    await big.keyboard.press("End");
    out.big.afterEnd = await count();
    out.big.focusedLast = await big.evaluate(() => document.activeElement.dataset.index);
    await big.keyboard.press("Enter");
    out.big.openedTitle = await big.locator("#details-title").textContent();
    await big.close();
  }
  // the same page served over HTTP (a loopback server of the test) works alike
  if (plan.httpUrl) {
    const web = await b.context.newPage();
    web.on("console", (m) => { if (m.type() === "error") out.errors.push(`http console: ${m.text()}`); });
    web.on("pageerror", (e) => out.errors.push(`http pageerror: ${e}`));
    const resp = await web.goto(plan.httpUrl);
    await web.waitForSelector("html[data-ready='1']");
    out.http = { status: resp.status(), rows: await web.locator("#file-table tbody tr").count() };
    await web.close();
  }
  out.requests = b.requests;
} catch (e) {
  out.exception = String(e && e.stack || e);
} finally {
  await b.close();
}
console.log(JSON.stringify(out));
