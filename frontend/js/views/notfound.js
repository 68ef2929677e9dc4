// Any hash no view claims.

import { h, replace } from "../dom.js";
import { pageHead } from "../widgets/page.js";

export default {
  path: "/__notfound__",
  title: () => "Page not found",
  async render(outlet, params) {
    replace(outlet,
      pageHead({ title: "Page not found" }),
      h("div", { class: "notice notice-info" },
        "There is no page at ", h("code", {}, `#${params.path || ""}`), ". ",
        h("a", { href: "#/units" }, "Go to the units list"), "."));
  },
};
