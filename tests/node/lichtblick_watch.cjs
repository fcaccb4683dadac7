// Watch a live flight in Lichtblick's web app (the open-source fork of Foxglove), the way a
// user does: headless Chromium (driven with puppeteer-core, no browser of its own) opens the
// app at a URL that names the Foxglove WebSocket data source and a layout to import, waits
// until the layout's panels are up (prints "app ready"), opens the Topics sidebar, and when the
// file SHOOT appears takes a PNG screenshot and writes what the page shows as JSON: its text
// (the Topics list with each topic's message count), the panel ids, the Alerts tab's text.
//   node lichtblick_watch.cjs APP_URL OUT.json OUT.png SHOOT [CHROMIUM]
// APP_URL carries ?ds=foxglove-websocket&ds.url=ws://...&layoutUrl=http://.../layout.json.
// Run it only inside a loopback-only network namespace (Chromium calls Google's services).
const fs = require("fs");
const puppeteer = require("puppeteer-core");

const [appUrl, outJson, outPng, shoot, chromium] = process.argv.slice(2);
const READY_TIMEOUT_MS = 120000; // the app's first load on a busy 2-core machine

function sleep(ms) {
  return new Promise((resolve) => setTimeout(resolve, ms));
}

// what the page shows: its text, the panels' titles, the topics listed in the Topics sidebar
function pageState() {
  return {
    text: document.body.innerText,
    panelIds: [...document.querySelectorAll("[data-testid]")]
      .map((e) => e.getAttribute("data-testid"))
      .filter((id) => /^panel-mosaic-container|!/.test(id)),
    canvases: document.querySelectorAll("canvas").length,
  };
}

async function clickByText(page, text) {
  const handles = await page.$$("button, [role=tab]");
  for (const h of handles) {
    const label = await h.evaluate((e) => `${e.innerText} ${e.getAttribute("aria-label") ?? ""}`);
    if (label.includes(text)) {
      await h.click();
      return true;
    }
  }
  return false;
}

async function main() {
  const browser = await puppeteer.launch({
    executablePath: chromium || "/usr/bin/chromium",
    headless: true,
    args: ["--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--no-first-run",
      "--disable-background-networking", "--disable-component-update",
      "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--window-size=1600,1000"],
    defaultViewport: { width: 1600, height: 1000 },
  });
  const consoleLines = [];
  try {
    const page = await browser.newPage();
    page.on("console", (m) => consoleLines.push(`${m.type()}: ${m.text()}`.slice(0, 500)));
    page.on("pageerror", (e) => consoleLines.push(`pageerror: ${e}`.slice(0, 500)));
    await page.goto(appUrl, { waitUntil: "domcontentloaded", timeout: READY_TIMEOUT_MS });
    console.log("page loaded");
    await page.waitForFunction(() => document.querySelectorAll("canvas").length > 0,
      { timeout: READY_TIMEOUT_MS });
    console.log("app ready");
    const topicsTab = await clickByText(page, "Topics");
    while (!fs.existsSync(shoot)) {
      await sleep(200);
    }
    const asked = Date.now();
    await page.screenshot({ path: outPng, optimizeForSpeed: true });
    console.log(`screenshot ${(Date.now() - asked) / 1000} s after it was asked for`);
    const state = await page.evaluate(pageState);
    state.topicsTabClicked = topicsTab;
    state.alertsTabClicked = await clickByText(page, "Alerts");
    await sleep(1000);
    state.alertsText = await page.evaluate(() => document.body.innerText);
    state.console = consoleLines.slice(-200);
    fs.writeFileSync(outJson, JSON.stringify(state, null, 1));
    console.log("watched");
  } finally {
    await browser.close();
  }
}

main().catch((e) => {
  console.error(e);
  fs.writeFileSync(outJson + ".error", `${e}\n${consoleLines.join("\n")}`);
  process.exit(1);
});
