import { api, ApiError } from '../api.js';
import { h } from '../ui.js';

export async function render(view, _params, ctx) {
  const error = h('div', { id: 'login-error', class: 'message error', role: 'alert', hidden: true });
  const email = h('input', { id: 'login-email', type: 'email', autocomplete: 'username', required: true });
  const password = h('input', { id: 'login-password', type: 'password', autocomplete: 'current-password', required: true });
  const submit = h('button', { id: 'login-submit', type: 'submit' }, 'Log in');
  const form = h('form', { id: 'login-form', class: 'card login', novalidate: true },
    h('h1', {}, 'Log in to genulab'),
    h('label', { for: 'login-email' }, 'E-mail'), email,
    h('label', { for: 'login-password' }, 'Password'), password,
    h('p', {}, submit), error);
  form.addEventListener('submit', async (e) => {
    e.preventDefault();
    error.hidden = true;
    if (!email.value || !password.value) {
      error.textContent = 'Enter your e-mail and password.';
      error.hidden = false;
      return;
    }
    submit.disabled = true;
    try {
      ctx.state.me = await api('POST', '/api/auth/login', { email: email.value, password: password.value });
      location.hash = '#/patients';
    } catch (err) {
      error.textContent = err instanceof ApiError && err.status === 401 ? 'Wrong e-mail or password.' : err.message;
      error.hidden = false;
      password.select();
    } finally {
      submit.disabled = false;
    }
  });
  view.append(form);
  email.focus();
}
