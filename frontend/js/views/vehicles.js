// #/vehicles: flight controllers (PX4, ArduPilot) connected over MAVLink, their IMUs,
// their parameters, and "Write calibration": an approved calibration of one of their
// IMUs written into the vehicle, read back and verified, and the record of its writes
// with "Undo" (vehicle-writes.js; docs/vehicles.md). Requests go
// through api.js's methods; words are a technician's, details behind a disclosure.

import { api, hasRole, ApiError } from "../api.js";
import { h, replace, loading, table } from "../dom.js";
import { href } from "../router.js";
import { badge } from "../widgets/badges.js";
import { errorNotice } from "../widgets/notice.js";
import { card, pageHead } from "../widgets/page.js";
import { fmt, kindWord, writeFailure, writeSuccess, writesSection } from "./vehicle-writes.js";

const AUTOPILOT = { px4: "PX4", ardupilot: "ArduPilot" };

function statusBadge(status) {
  const kind = status === "streaming" ? "pass" : status === "disconnected" || status === "error" ? "fail" : "neutral";
  return badge(status === "streaming" ? "connected" : status, kind, { "data-testid": "vehicle-status" });
}

/** The approved calibrations in force of one IMU's unit, with a Write button and an inline confirmation each. */
async function writeSection(imu, vehicle, ctx, onWritten) {
  const box = h("div", { class: "vehicle-write", "data-testid": `write-${imu.id}` });
  let cals;
  try {
    cals = await api.unitCalibrations(imu.serial, { signal: ctx.signal });
  } catch (err) {
    if (err instanceof ApiError && err.status === 404) {
      return replace(box, h("span", { class: "hint" }, "Not registered as a unit yet: register it under its serial to calibrate it. ",
        h("a", { href: href("/units") }, "Units")));
    }
    return replace(box, errorNotice(err));
  }
  const approved = cals.filter((c) => c.status === "approved");
  if (!approved.length) return replace(box, h("span", { class: "hint" }, "No approved calibration yet. ",
    h("a", { href: href("/units", imu.serial) }, "Open the unit")));
  if (!hasRole("supervisor", "admin")) {
    return replace(box, h("span", { class: "hint" }, "A supervisor writes approved calibrations into the vehicle."));
  }
  const result = h("div", { "aria-live": "polite" });
  const buttons = approved.map((c) => {
    const kind = kindWord(c.kind);
    const confirmBox = h("div", { class: "confirm", hidden: true, "data-testid": `confirm-${c.id}` });
    const open = h("button", { type: "button", class: "button", "data-testid": `write-${c.id}` }, `Write calibration: ${kind}, revision ${c.revision}`);
    open.addEventListener("click", () => {
      const go = h("button", { type: "button", class: "button button-primary", "data-testid": `confirm-write-${c.id}` }, "Write into the vehicle");
      const cancel = h("button", { type: "button", class: "button" }, "Cancel");
      replace(confirmBox,
        h("p", {}, `Write the ${kind} calibration (revision ${c.revision}) of unit ${imu.serial} into IMU ${imu.instance} of this ${AUTOPILOT[vehicle.autopilot] || "vehicle"}? `
          + "Its calibration parameters change now; each is read back and checked, and the values it replaces are kept so the write can be undone."),
        h("div", { class: "form-actions" }, go, cancel));
      confirmBox.hidden = false;
      open.disabled = true;
      cancel.addEventListener("click", () => { confirmBox.hidden = true; open.disabled = false; });
      go.addEventListener("click", async () => {
        go.disabled = true;
        cancel.disabled = true;
        replace(result, loading("Writing and reading back"));
        try {
          const out = await api.applyCalibration(c.id, { device: vehicle.id }, { signal: ctx.signal });
          replace(result, writeSuccess(out));
          onWritten();
        } catch (err) {
          if (err && err.name === "AbortError") return;
          replace(result, writeFailure(err));
        } finally {
          confirmBox.hidden = true;
          open.disabled = false;
        }
      });
    });
    return h("div", {}, open, confirmBox);
  });
  return replace(box, buttons, result);
}

function parametersSection(vehicle, ctx) {
  const body = h("div", {}, loading("Reading the parameters"));
  const filter = h("input", { type: "search", id: `filter-${vehicle.id}`, placeholder: "e.g. CAL_ACC or INS_ACC", "data-testid": "param-filter" });
  let params = {};
  const draw = () => {
    const f = filter.value.trim().toUpperCase();
    const names = Object.keys(params).filter((n) => !f || n.includes(f)).sort();
    replace(body, table({ head: [h("th", {}, "Parameter"), h("th", {}, "Value")], testid: "parameters",
      rows: names.map((n) => h("tr", { "data-param": n }, h("td", { class: "mono" }, n), h("td", { class: "num" }, fmt(params[n])))) }),
      h("p", { class: "hint" }, `${names.length} of ${Object.keys(params).length} parameters`));
  };
  filter.addEventListener("input", draw);
  const load = async () => {
    try {
      params = await api.deviceParameters(vehicle.id, { signal: ctx.signal });
      draw();
    } catch (err) {
      if (err && err.name !== "AbortError") replace(body, errorNotice(err, { retry: load }));
    }
  };
  load();
  return { el: h("div", {}, h("label", { for: `filter-${vehicle.id}` }, "Find a parameter"), " ", filter, body), reload: load };
}

async function vehicleCard(vehicle, devices, ctx) {
  const imus = devices.filter((d) => d.kind === "imu" && d.vehicle === vehicle.id);
  const params = parametersSection(vehicle, ctx);
  const writes = writesSection(vehicle, ctx, params.reload);
  const written = () => { params.reload(); writes.reload(); };
  const rows = await Promise.all(imus.map(async (imu) => h("tr", { "data-imu": imu.id },
    h("td", {}, `IMU ${imu.instance}`),
    h("td", { class: "mono" }, imu.serial || "\u2014"),
    h("td", {}, imu.temperature_c != null ? `${imu.temperature_c.toFixed(1)} \u00b0C` : "\u2014"),
    h("td", {}, await writeSection(imu, vehicle, ctx, written)))));
  const facts = [
    ["Autopilot", `${AUTOPILOT[vehicle.autopilot] || vehicle.autopilot || "unknown"} ${vehicle.firmware || ""}`.trim()],
    ["Link", vehicle.status === "streaming" ? "answering" : "not answering: check its cable or radio"],
    vehicle.simulated ? ["Note", "Simulated flight controller"] : null,
  ].filter(Boolean);
  const link = h("details", {}, h("summary", {}, "Connection details"),
    h("dl", { class: "props" }, [["Connection", vehicle.port || "\u2014"], ["Message", vehicle.message || "\u2014"],
      ["Autopilot id", vehicle.uid || "\u2014"], ["Parameters", String(vehicle.parameter_count ?? "\u2014")]]
      .map(([k, v]) => [h("dt", {}, k), h("dd", { class: "mono" }, v)])));
  return card(`${AUTOPILOT[vehicle.autopilot] || "Vehicle"} flight controller`, [
    h("div", {}, statusBadge(vehicle.status)),
    h("dl", { class: "props" }, facts.map(([k, v]) => [h("dt", {}, k), h("dd", {}, v)])),
    link,
    h("h3", {}, "Its IMUs"),
    table({ head: [h("th", {}, "IMU"), h("th", {}, "Unit serial"), h("th", {}, "Temperature"), h("th", {}, "Calibration")], rows, testid: "vehicle-imus" }),
    h("h3", {}, "Writes into this vehicle"),
    writes.el,
    h("details", { "data-testid": "vehicle-parameters" }, h("summary", {}, "Parameters"), params.el),
  ], { testid: `vehicle-${vehicle.id}` });
}

export default {
  path: "/vehicles",
  section: "vehicles",
  nav: { label: "Vehicles", order: 45 },
  title: "Vehicles",
  async render(outlet, _params, ctx) {
    replace(outlet, pageHead({ title: "Vehicles", meta: "Flight controllers connected to the workbench, their IMUs and their parameters" }),
      loading("Looking for vehicles"));
    let devices;
    try {
      devices = await api.devices({ signal: ctx.signal });
    } catch (err) {
      if (err && err.name === "AbortError") return;
      replace(outlet, pageHead({ title: "Vehicles" }), errorNotice(err, { retry: () => this.render(outlet, _params, ctx) }));
      return;
    }
    const vehicles = devices.filter((d) => d.kind === "vehicle");
    if (!vehicles.length) {
      replace(outlet, pageHead({ title: "Vehicles" }), h("p", { class: "hint", "data-testid": "no-vehicles" },
        "No flight controller is connected. Connect one by its USB cable or telemetry link, then reload this page."));
      return;
    }
    const cards = await Promise.all(vehicles.map((v) => vehicleCard(v, devices, ctx)));
    if (ctx.signal.aborted) return;
    replace(outlet, pageHead({ title: "Vehicles" }), cards);
  },
};
