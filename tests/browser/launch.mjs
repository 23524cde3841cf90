// Shared launcher: Debian's chromium driven by playwright-core (no browser download).
import { chromium } from "playwright-core";
import { existsSync, mkdtempSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";

export const CHROMIUM = process.env.ROTCLEAN_CHROMIUM || "/usr/bin/chromium";
export const ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
  "--no-first-run", "--disable-background-networking", "--disable-component-update",
  "--disable-sync"];

/** A persistent context in a fresh user-data-dir; returns {context, requests, close}.
 *  Requests to anything but file:, data: and the origins in `allow` are refused and listed. */
export async function launch({ width = 1280, height = 800, allow = [] } = {}) {
  if (!existsSync(CHROMIUM)) {
    throw new Error(`chromium not found at ${CHROMIUM}: apt-get install -y chromium`);
  }
  const dir = mkdtempSync(join(tmpdir(), "rotclean-chromium-"));
  const context = await chromium.launchPersistentContext(dir, {
    executablePath: CHROMIUM, headless: true, args: ARGS,
    viewport: { width, height }, deviceScaleFactor: 1,
  });
  // no network: anything but file:// (and data:) is refused and recorded
  const requests = [];
  await context.route("**/*", (route) => {
    const url = route.request().url();
    if (url.startsWith("file:") || url.startsWith("data:") ||
        allow.some((o) => url.startsWith(o + "/"))) return route.continue();
    requests.push(url);
    return route.abort();
  });
  return {
    context, requests,
    async close() {
      await context.close();
      rmSync(dir, { recursive: true, force: true });
    },
  };
}
