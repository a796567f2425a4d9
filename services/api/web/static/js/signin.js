// Sign-in with an API token (from `keyprint tokens create --role ROLE`), kept in localStorage.

import { identify, session } from "./auth.js";
import { ApiError, setToken } from "./api.js";
import { h } from "./dom.js";
import { navigate } from "./app.js";

export function render(main, _params, query) {
  const err = h("p", { class: "form-error", role: "alert", id: "signin-error" });
  const input = h("input", {
    id: "token", name: "token", type: "password", required: true, autocomplete: "current-password",
    spellcheck: "false", "aria-describedby": "token-help signin-error", placeholder: "kp_…",
  });
  const form = h("form", { class: "card signin", "aria-labelledby": "signin-title" },
    h("h1", { id: "signin-title" }, "Sign in to Keyprint"),
    h("input", { type: "text", name: "username", autocomplete: "username", value: "keyprint-token", hidden: true, "aria-hidden": "true", tabindex: "-1" }),
    h("label", { for: "token" }, "API token"),
    input,
    h("p", { class: "help", id: "token-help" },
      "Ask an administrator for a token (", h("code", {}, "keyprint tokens create --role submitter"),
      "). It is stored in this browser only."),
    err,
    h("button", { class: "btn btn-primary", type: "submit" }, "Sign in"),
  );
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    err.textContent = "";
    const token = input.value.trim();
    try {
      await identify(token);
      if (session.role === "printer") {
        setToken("");
        session.role = null;
        err.textContent = "This is a printer daemon's token; sign in with a person's token.";
        return;
      }
      const next = query.get("next");
      navigate(next && next.startsWith("/") && !next.startsWith("//") ? next : "/", { replace: true });
    } catch (e) {
      setToken("");
      err.textContent = e instanceof ApiError && e.status === 401 ? "That token is not valid." : `Could not sign in: ${e.message}`;
    }
  });
  main.append(h("div", { class: "signin-wrap" }, form));
  input.focus();
}
